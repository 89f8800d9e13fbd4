#pragma once
// The parts of a packed operator, so a pre-packed weights file (weights/prepacked.hpp,
// `nemo pack`) can hold what loading computes and a later load can skip the computing.
// Each packed operator stores itself under a key as integer lists, float arrays and packed
// weights (the file layer decides how they are laid out) and restores itself from them.
// A source throws nemo::Error naming the file and the part when one is missing or damaged.
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "kernels/gemm.hpp"

namespace nemo::kernels {

class PackSink {
public:
    virtual ~PackSink() = default;
    virtual void ints(const std::string& name, std::vector<int64_t> values) = 0;
    virtual void floats(const std::string& name, std::span<const float> values) = 0;
    virtual void weights(const std::string& name, const PackedWeights& w) = 0;
};

class PackSource {
public:
    virtual ~PackSource() = default;
    // Exactly `count` integers.
    virtual std::vector<int64_t> ints(const std::string& name, size_t count) const = 0;
    // Exactly `count` finite floats.
    virtual std::vector<float> floats(const std::string& name, int64_t count) const = 0;
    // Packed weights of the recorded shape, finite, in the model's precision.
    virtual PackedWeights weights(const std::string& name) const = 0;
};

}  // namespace nemo::kernels

#include "core/error.hpp"

namespace nemo::kernels {

// Checks on restored parts, so a damaged file fails by name instead of in a kernel.
inline void expect_dims(bool ok, const std::string& name, const std::vector<int64_t>& dims) {
    std::string s;
    for (int64_t d : dims) s += (s.empty() ? "" : ", ") + std::to_string(d);
    NEMO_CHECK(ok, "packed operator ", name, ": bad dimensions [", s, "]");
}

inline void expect_shape(const PackedWeights& w, int64_t n, int64_t k, const std::string& name) {
    NEMO_CHECK(w.n() == n && w.k() == k, "packed weights ", name, " are [", w.n(), ", ", w.k(),
               "], expected [", n, ", ", k, "]");
}

}  // namespace nemo::kernels
