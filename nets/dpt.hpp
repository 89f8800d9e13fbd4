#pragma once
// The dense prediction head of the decoder (reference-model.md 7.3-7.5):
// DPT head (prescale branches, scratch convs, four fusion blocks, head, patch_linear
// re-tiling), the linear head alternative, and the postprocess into the six maps.
// All maps are channels last (NHWC). Widths are read from the weights' shapes.
#include <array>
#include <cstdint>
#include <span>
#include <string>

#include "core/tensor.hpp"
#include "kernels/conv.hpp"
#include "nets/dpt_fused.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

namespace nemo::nets {

// The decoder's result per query image, named as the published result dict.
// A map is undefined (Tensor::defined() false) when the head has too few channels
// for it (postprocess fills channel k only if C > k; the linear head has 3 or 4).
struct DecodedMaps {
    Tensor pts3d;              // [B, S, S, 3], NeMO coordinates
    Tensor conf;               // [B, S, S]
    Tensor depth_scaled;       // [B, S, S]
    Tensor depth_scaled_conf;  // [B, S, S]
    Tensor mask;               // [B, S, S] modal, sigmoid
    Tensor mask_full;          // [B, S, S] amodal, sigmoid
};

// Postprocess of a raw head map [B, S, S, C] (C >= 3) by the given modes.
DecodedMaps postprocess(const Tensor& raw, const weights::OutputMode& depth_mode,
                        const weights::OutputMode& conf_mode);

// Intermediate maps of one DptHead::forward_raw call, for golden tests (index k-1 for
// stage k; all [B, h, w, c]).
struct DptTrace {
    std::array<Tensor, 4> act;       // dpt.act_<k>: after act_k_prescale
    std::array<Tensor, 4> layer_rn;  // dpt.layer_<k>_rn
    std::array<Tensor, 4> path;      // dpt.path_<k>: refinenet outputs
    Tensor head;                     // dpt.head [B, 16g, 16g, C], before patch_linear
};

class DptHead {
public:
    // prefix: the regression head's prefix with trailing dot, e.g.
    // "dense_xyz_mapping.regression_head."; tensors are read from prefix + "dpt.*".
    static DptHead load(weights::Loader& loader, const std::string& prefix,
                        const weights::ModelConfig& config);

    // token_maps: at least four [B, g*g, d]; the first four are used.
    // Returns the postprocessed maps, S = P * g.
    DecodedMaps forward(std::span<const Tensor> token_maps, int64_t g) const;
    // The map before postprocess, [B, S, S, C]. Fills *trace when given (then the
    // trace-only intermediates that the fused operators skip are computed as well).
    Tensor forward_raw(std::span<const Tensor> token_maps, int64_t g,
                       DptTrace* trace = nullptr) const;
    // Floating-point operations forward_raw executes (multiply-add = 2) for B images.
    double flops(int64_t batch, int64_t g) const;

    // Images per pass through the head; 0 (default) picks it so the largest intermediate
    // map stays near 64 MB. The result does not depend on it.
    void set_batch_chunk(int64_t images) { chunk_ = images; }

    int64_t out_channels() const { return channels_; }
    int64_t patch_size() const { return patch_; }

private:
    struct ResidualUnit {
        kernels::PackedConv conv1, conv2;  // 3x3, bias; conv1 with ReLU
    };
    struct Fusion {
        bool has_unit1 = false;  // refinenet4 has no resConfUnit1
        ResidualUnit unit1, unit2;
        kernels::PackedConv out_conv;  // 1x1, applied before the upsample (exact); refinenet1's
                                       // is folded into head0_ (kept for the trace)
    };
    struct Prescale {
        kernels::PackedConv proj;         // conv1x1 d -> d
        kernels::PackedConvTranspose up;  // act_1, act_2 (k = s = 4, 2): only for the trace
        kernels::PackedConv down;         // act_4: conv3x3 s2 p1
    };
    std::array<Prescale, 4> prescale_;
    // scratch.layer3_rn / layer4_rn (3x3 p1, no bias); layer1/2_rn live in fused_up_.
    std::array<kernels::PackedConv, 2> layer_rn_;
    // act_1 / act_2: conv1x1 + ConvTranspose + layerK_rn as one exact operator.
    std::array<FusedUpConv3x3, 2> fused_up_;
    std::array<Fusion, 4> refinenet_;
    // refinenet1's out_conv + its upsample + head.0, and head.1 (upsample) + head.2 + ReLU,
    // each one exact UpsampleConv3x3; head.4 is a plain 1x1.
    UpsampleConv3x3 head0_, head2_;
    kernels::PackedConv head4_;
    // [C*P*P, C*16*16], rows permuted to (py, px, c) and columns to (row, col, c).
    kernels::PackedWeights patch_linear_;
    std::vector<float> patch_linear_bias_;
    weights::OutputMode depth_mode_, conf_mode_;
    int64_t dim_ = 0, features_ = 0, channels_ = 0, patch_ = 0;
    int64_t chunk_ = 0;
};

// head_type=linear: one Linear d -> C*P*P on the last token map, pixel-shuffled.
// Its modes are fixed by the published code (depth tanh [-1,1], conf tanh [1,2]).
class LinearHead {
public:
    // Reads prefix + "proj.weight" / "proj.bias".
    static LinearHead load(weights::Loader& loader, const std::string& prefix,
                           const weights::ModelConfig& config);
    // Uses the last of token_maps, [B, g*g, d].
    DecodedMaps forward(std::span<const Tensor> token_maps, int64_t g) const;
    Tensor forward_raw(std::span<const Tensor> token_maps, int64_t g) const;  // [B,S,S,C]
    double flops(int64_t batch, int64_t g) const;

private:
    kernels::PackedWeights proj_;
    std::vector<float> bias_;
    int64_t dim_ = 0, channels_ = 0, patch_ = 0;
};

}  // namespace nemo::nets
