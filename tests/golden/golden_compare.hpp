#pragma once
// Shared by the golden tests: the two reference models, their files, the comparison by
// relative L2 error whose failure message names stage, tensor, error and bound, and the
// decoder's six output maps by name.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <sstream>
#include <string>
#include <vector>

#include "core/tensor.hpp"
#include "nets/model.hpp"
#include "weights/safetensors.hpp"

namespace golden {

// The models made by tests/reference/make_golden.py (see tests/golden/README.md).
inline const char* const kModels[] = {"postnorm_posenc", "prenorm_bnout"};

inline std::string model_file(const std::string& model, const std::string& file) {
    return std::string(NEMO_TESTS_DIR) + "/golden/" + model + "/" + file;
}

inline nemo::weights::SafeTensorsFile open(const std::string& model, const std::string& file) {
    return nemo::weights::SafeTensorsFile::open(model_file(model, file));
}

// ||got - want|| / ||want||, accumulated in double.
inline double relative_l2(const nemo::Tensor& got, const nemo::Tensor& want) {
    double num = 0, den = 0;
    for (int64_t i = 0; i < want.numel(); ++i) {
        const double d = double(got.data()[i]) - double(want.data()[i]);
        num += d * d;
        den += double(want.data()[i]) * double(want.data()[i]);
    }
    return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

// The share of values on the same side of 0.5 in a and b (binary masks agreeing).
inline double mask_agreement(const nemo::Tensor& a, const nemo::Tensor& b) {
    int64_t agree = 0;
    for (int64_t i = 0; i < a.numel(); ++i) agree += (a.data()[i] > 0.5f) == (b.data()[i] > 0.5f);
    return a.numel() ? double(agree) / double(a.numel()) : 1.0;
}

// Checks got against the reference tensor and prints the measured error either way.
inline void check(const std::string& model, const std::string& stage, const std::string& tensor,
                  const nemo::Tensor& got, const nemo::Tensor& want, double bound) {
    std::ostringstream where;
    where << model << ": stage " << stage << ", tensor " << tensor;
    INFO(where.str());
    REQUIRE(got.defined());
    INFO("engine shape " << got.shape_str() << ", reference shape " << want.shape_str());
    REQUIRE(got.numel() == want.numel());
    const double err = relative_l2(got, want);
    bool finite = true;
    for (float v : got.values()) finite = finite && std::isfinite(v);
    std::printf("golden %-40s relative L2 %.3e (bound %.0e)\n", where.str().c_str(), err, bound);
    std::ostringstream msg;
    msg << where.str() << ": relative L2 error " << err << " exceeds the bound " << bound;
    if (!finite || !(err <= bound)) FAIL_CHECK(msg.str() << (finite ? "" : " (non-finite values)"));
}

// The decoder's output maps as the reference names them.
inline const char* const kMaps[] = {"pts3d", "conf", "depth_scaled", "depth_scaled_conf", "mask",
                                    "mask_full"};

inline const nemo::Tensor& map_of(const nemo::DecodedMaps& m, const std::string& name) {
    if (name == "pts3d") return m.pts3d;
    if (name == "conf") return m.conf;
    if (name == "depth_scaled") return m.depth_scaled;
    if (name == "depth_scaled_conf") return m.depth_scaled_conf;
    if (name == "mask") return m.mask;
    return m.mask_full;
}

// The images of a batch [n, ...] as a list.
inline std::vector<nemo::Tensor> images_of(const nemo::Tensor& batch) {
    std::vector<nemo::Tensor> out;
    for (int64_t i = 0; i < batch.size(0); ++i) out.push_back(batch[i]);
    return out;
}

}  // namespace golden
