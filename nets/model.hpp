#pragma once
// The public model: one weights file loaded once, then encode (template images -> NeMO)
// and decode (NeMOs x query images -> dense maps). A Model is a cheap handle (copies share
// the loaded weights); every method is const and may be called from several threads at
// once on the same Model.
#include <cstdint>
#include <memory>
#include <span>
#include <string>

#include "core/tensor.hpp"
#include "nets/decoder.hpp"
#include "nets/dpt.hpp"
#include "nets/encoder.hpp"
#include "nets/nemo_object.hpp"
#include "nets/vit.hpp"
#include "weights/config.hpp"

namespace nemo {

namespace weights {
class PackRecorder;
}

using nets::DecodedMaps;
using nets::NemoObject;
using nets::Similarity;

struct LoadOptions {
    // The arithmetic of every product with weights (kernels::Precision). f32, the default
    // for every weights dtype, computes what PyTorch computes with the file's values: a
    // BF16 file's weights still stay bf16 in memory (widened exactly in the kernels), so
    // its memory saving needs no option. bf16 also rounds F32/F16 weights to bf16 and, on
    // CPUs with bf16 dot products, the activations entering each product: faster, less
    // exact (docs/performance.md, "bf16"). The layers the encoder's UDF gradient flows
    // through (point encoder, lifting, UDF) stay f32 in both: bf16 there moves the surface
    // points 6x more.
    kernels::Precision precision = kernels::Precision::f32;
    // The packing cache (weights/pack_cache.hpp): a plain weights file is packed on its
    // first load into a pre-packed copy in `cache_dir`, and later loads map that copy (the
    // same numbers, loaded several times faster). `cache_dir` empty: $NEMO_CACHE_DIR, else
    // $XDG_CACHE_HOME/nemo-cpp, else ~/.cache/nemo-cpp ("off" in either: no cache).
    // cache = false loads the file as it is. A copy that cannot be read or written is
    // a warning (core/log.hpp: on stderr unless an embedder routes it) and the file is
    // loaded as it is.
    bool cache = true;
    std::string cache_dir{};
};

// Seconds of one decode by stage.
struct DecodeTimes {
    double preprocess = 0, backbone = 0, tokens = 0, head = 0;
};
// How a decode pairs queries with NeMOs, and what it reports.
struct DecodeOptions {
    // Accept NeMOs encoded with other weights (model_fingerprint is not identity()).
    bool force = false;
    // Empty: every query against every NeMO, result row k * Q + q for NeMO k and query q
    // (Q = queries.size()). Else Q indices: query i against NeMO nemo_of[i], row i.
    std::span<const int64_t> nemo_of{};
    DecodeTimes* times = nullptr;  // if given, receives the stages' times
};


class Model {
public:
    // Opens a weights file (safetensors, metadata format "nemo-model" with the checkpoint
    // config as JSON) and builds every module. All missing, mis-shaped, unexpected or
    // inconsistent tensors are reported together in one nemo::Error naming the file.
    // A pre-packed file (`nemo pack`) loads the same way, mapping its panels instead of
    // computing them; it must be loaded with the precision it was packed with. A plain
    // file goes through the packing cache (LoadOptions::cache).
    static Model load(const std::string& weights_path, const LoadOptions& options = {});
    // Writes a pre-packed copy of a weights file (weights/prepacked.hpp) to `out_path`,
    // atomically: loads it as load() does, recording every packed operator. The copy
    // holds the model's identity, so NeMOs of either file decode with the other.
    static void pack(const std::string& weights_path, const std::string& out_path,
                     const LoadOptions& options = {});

    const std::string& path() const;
    const weights::ModelConfig& config() const;
    kernels::Precision precision() const;
    // What every NeMO it encodes records (model_fingerprint) and decode, transform and concat
    // compare (weights/identity.hpp): "checkpoint:<id>" when the file has metadata
    // checkpoint_id (shared by the F32/F16/BF16 files of one checkpoint; the file is then not
    // hashed at load), else SafeTensorsFile::fingerprint() of the file.
    const std::string& identity() const;
    int64_t image_size() const;  // S
    int64_t token_grid() const;  // g = S / P
    int64_t width() const;       // d, the NeMO feature width

    // Templates: RGB [H, W, 3] floats in [0, 1], any size (preprocessed here, section 2);
    // the first is the anchor. sample_points [n, 3] in [-1, 1]^3.
    NemoObject encode(std::span<const Tensor> templates, const Tensor& sample_points) const;
    // n points uniform in [-1, 1]^3 from `seed` (nets::random_sample_points).
    NemoObject encode(std::span<const Tensor> templates, int64_t num_points,
                      uint64_t seed) const;

    using DecodeTimes = nemo::DecodeTimes;
    using DecodeOptions = nemo::DecodeOptions;
    // Queries (RGB [H, W, 3] in [0, 1], any size) against NeMOs, in one batch. Each NeMO's
    // K/V are projected once and shared by its queries; the backbone runs once per query.
    DecodedMaps decode(std::span<const NemoObject> nemos, std::span<const Tensor> queries,
                       const DecodeOptions& options = {}) const;
    DecodedMaps decode(const NemoObject& nemo, std::span<const Tensor> queries,
                       const DecodeOptions& options = {}) const;

    // The same on images already preprocessed: templates / queries [t, S, S, 3] normalized.
    NemoObject encode_preprocessed(const Tensor& templates, const Tensor& sample_points) const;
    DecodedMaps decode_preprocessed(std::span<const NemoObject> nemos, const Tensor& queries,
                                    bool force = false) const;

    // What a stream (nets/stream.hpp) keeps across frames: a NeMO's K/V for every decoder
    // layer that attends to it, projected once (the NeMO is checked as in decode()).
    using Memory = nets::TokenDecoder::Memory;
    Memory project(const NemoObject& nemo, bool force = false) const;
    // decode() against NeMOs already projected (a stream's); options.force is not read.
    DecodedMaps decode(std::span<const Memory> memories, std::span<const Tensor> queries,
                       const DecodeOptions& options) const;
    // Preprocessed queries [Q, S, S, 3]; result row b decodes query query_of[b] against
    // *memories[b] (memories.size() == query_of.size(), every index < Q). `times`, if
    // given, receives the backbone, token decoder and head times.
    DecodedMaps decode_preprocessed(const Tensor& queries, std::span<const Memory* const> memories,
                                    std::span<const int64_t> query_of, DecodeTimes* times = nullptr) const;

    // NeMO operations that need the model (features_3d_updated is recomputed with its
    // point encoder) or check that the objects belong to it. `force` as in decode().
    NemoObject transform(const NemoObject& nemo, const Similarity& T, bool force = false) const;
    // A copy with features_3d_updated = features_3d + point_encoder(surface_points).
    NemoObject update(const NemoObject& nemo, bool force = false) const;
    // All of `nemos` in order (nets::concatenate): same object and anchor, this model's.
    NemoObject concat(std::span<const NemoObject> nemos, bool force = false) const;

    // The modules, for stage tests, benchmarks and tools.
    const nets::Backbone& backbone() const;
    const nets::Encoder& encoder() const;
    const nets::TokenDecoder& token_decoder() const;
    const nets::DptHead* dpt_head() const;        // null unless head_type is dpt
    const nets::LinearHead* linear_head() const;  // null unless head_type is linear

    // Floating-point operations (multiply-add = 2) of decoding Q queries against K NeMOs of
    // n points each, by part: backbone, NeMO K/V projections, token stack, head.
    struct DecodeFlops {
        double backbone = 0, memory = 0, tokens = 0, head = 0;
        double total() const { return backbone + memory + tokens + head; }
    };
    DecodeFlops decode_flops(int64_t nemos, int64_t queries, int64_t points) const;

private:
    struct Impl;
    std::shared_ptr<const Impl> impl_;
    // How build() goes: with a recorder, the packed operators are recorded and, once the
    // model is built, written to out_path (for the cache: a failed write is a warning
    // through core/log.hpp, not an error). source: the path the model reports, when the file built is
    // the cache's copy of it.
    struct BuildMode {
        weights::PackRecorder* recorder = nullptr;
        std::string out_path;
        bool to_cache = false;
        std::string source;
    };
    static Model build(const std::string& weights_path, const LoadOptions& options,
                       const BuildMode& mode);
    void check_nemo(const NemoObject& nemo, bool force, const char* what) const;
    void check_queries(const Tensor& queries) const;
};

}  // namespace nemo
