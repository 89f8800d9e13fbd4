#pragma once
// The token part of the dense xyz predictor (reference-model.md 7.1-7.2,
// `dense_xyz_mapping.{decoder,cross_attention,self_attention}.*`): query-image tokens
// attend to a NeMO's point features. T0 = the query tokens; each decoder layer, then each
// (cross_attention.i, self_attention.i) pair, produces a token map; all of them after T0
// are kept in order (the DPT head reads the first four).
//
// Batching: `B` token blocks of g*g rows, block b attending to NeMO memories[b]. Model
// arranges K NeMOs x Q queries NeMO-major (b = k * Q + q). A NeMO's K/V are projected once
// per layer (project_memory) and shared by every query that attends to it.
#include <cstdint>
#include <span>
#include <vector>

#include "core/tensor.hpp"
#include "nets/transformer.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

namespace nemo::nets {

class TokenDecoder {
public:
    // One NeMO's K/V for every layer that attends to it, in layer order.
    struct Memory {
        std::vector<MultiheadAttention::Memory> layers;
        int64_t points = 0;
    };

    // Reads decoder_layers `decoder.i`, and min(cross, self) (cross_attention.i,
    // self_attention.i) pairs (zip semantics) under `prefix` (e.g. "dense_xyz_mapping.").
    // Counts come from the config and are checked against the tensors.
    static TokenDecoder load(weights::Loader& loader, const std::string& prefix,
                             const weights::ModelConfig& config);

    int64_t width() const { return dim_; }
    // Token maps forward() returns: decoder layers + 2 per pair.
    int kept_maps() const { return int(decoder_.size() + 2 * cross_.size()); }

    // features_3d_updated [n, d] of one NeMO -> its K/V for every memory layer.
    Memory project_memory(const Tensor& features) const;
    // tokens [B, g*g, d]; memories.size() == B (block b uses *memories[b]) or 1 (all use
    // it). Returns the kept token maps, each [B, g*g, d].
    std::vector<Tensor> forward(const Tensor& tokens,
                                std::span<const Memory* const> memories) const;

    // Operations of the NeMO-side K/V projection for n points (once per NeMO), and of
    // forward() per query block of `tokens` rows attending to n points (multiply-add = 2).
    double memory_flops(int64_t n) const;
    double query_flops(int64_t tokens, int64_t n) const;

private:
    std::vector<DecoderLayer> decoder_;
    std::vector<CrossLayer> cross_;
    std::vector<SelfLayer> self_;
    int64_t dim_ = 0, ffn_ = 0;
};

}  // namespace nemo::nets
