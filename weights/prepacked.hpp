#pragma once
// Pre-packed weights files (`nemo pack`, docs/weights.md): a safetensors file that holds
// what loading a checkpoint computes -- every packed operator's panels (LayerScale and
// BatchNorm folded, Winograd and fused DPT forms made), laid out 64-byte aligned so that
// loading maps them instead of computing them -- plus the checkpoint's tensors that the
// model keeps as they are (norms, biases, embeddings), its metadata and a "nemo_packed"
// record: format version, panel width, precision, the model's identity, the operators'
// integer parts and the names and shapes of the checkpoint tensors folded away.
// Panels are the same on every ISA (kernels::kPanel), so one file serves x86-64 and
// aarch64; it is tied to a precision and to this packing format.
#include <map>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "kernels/packed_io.hpp"
#include "weights/safetensors.hpp"

namespace nemo::weights {

inline constexpr const char* kPackedKey = "nemo_packed";  // metadata key of the record
// Bumped whenever loading packs or folds differently: an older file is then refused
// with a message to pack again, never misread.
inline constexpr int kPackedVersion = 2;

bool is_prepacked(const SafeTensorsFile& file);

// Reads the parts of a pre-packed file. The record is parsed and checked when made
// (cheap: `nemo info` and the precision of a file need no more); check_mapped_panels()
// checks every panel at once, and every part is checked when handed out. Panels come as
// views of the file's mapping, not copies.
class PrepackedSource final : public kernels::PackSource {
public:
    explicit PrepackedSource(const SafeTensorsFile& file);

    kernels::Precision precision() const { return precision_; }
    const std::string& identity() const { return identity_; }
    // Checkpoint tensors folded into packed operators, with their shapes.
    const std::map<std::string, std::vector<int64_t>>& folded() const { return folded_; }
    // Tensors handed out so far (for the loader's check that every tensor is used).
    const std::set<std::string>& read() const { return read_; }

    // Checks every panel of the record that lies 64-byte aligned in the mapping (what
    // `nemo pack` writes): present, dtype and size, every value finite (int8: in [-127,
    // 127]), in one pass across
    // the threads that reads the file, not the mapping, so that no panel enters the RSS
    // before a product reads it. weights() then hands them out without a second look; any
    // other panel it checks as it copies it.
    void check_mapped_panels();

    std::vector<int64_t> ints(const std::string& name, size_t count) const override;
    std::vector<float> floats(const std::string& name, int64_t count) const override;
    kernels::PackedWeights weights(const std::string& name) const override;

private:
    struct Weights {
        int64_t n = 0, k = 0;
        kernels::Precision precision = kernels::Precision::f32;
    };
    // A recorded panel's bytes in the file and their dtype (F32, BF16 or I8); throws when
    // the file lacks it or holds it in another dtype or size.
    std::pair<const uint8_t*, DType> panel(const std::string& name) const;
    // Throws naming the first panel (in the order given) that holds Inf or NaN (an int8
    // one: -128, outside the symmetric range); `mapped`: the data are in the file's
    // mapping, and are read through the file.
    void check_panels(const std::vector<std::string>& names,
                      const std::vector<const uint8_t*>& data, bool mapped) const;

    const SafeTensorsFile& file_;
    kernels::Precision precision_ = kernels::Precision::f32;
    std::string identity_;
    std::map<std::string, std::vector<int64_t>> ints_, folded_;
    std::map<std::string, Weights> weights_;
    mutable std::set<std::string> read_;
    std::set<std::string> checked_;  // by check_mapped_panels()
};

// Collects the parts while a checkpoint loads (Loader with a sink), then writes the file.
class PackRecorder final : public kernels::PackSink {
public:
    void ints(const std::string& name, std::vector<int64_t> values) override;
    void floats(const std::string& name, std::span<const float> values) override;
    void weights(const std::string& name, const kernels::PackedWeights& w) override;

    // Writes `path` atomically: the panels, the float parts, then the source tensors named
    // in `kept` with their bytes unchanged; the source's metadata plus the record, in
    // which every other source tensor is listed as folded.
    void write(const SafeTensorsFile& source, const std::set<std::string>& kept,
               kernels::Precision precision, const std::string& identity,
               const std::string& path) const;

private:
    void claim(const std::string& name);
    std::set<std::string> names_;
    std::map<std::string, std::vector<int64_t>> ints_;
    std::vector<std::pair<std::string, kernels::PackedWeights>> weights_;
    std::vector<std::pair<std::string, std::vector<float>>> floats_;
};

}  // namespace nemo::weights
