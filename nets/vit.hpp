#pragma once
// The image backbone (reference-model.md sections 3-4): a DINOv2 ViT (vits14, vitb14,
// vitl14; `backbone.*`) followed by `backbone_out` (three conv3x3 + BatchNorm + LeakyReLU,
// only when the ViT width differs from backbone_out_dim). Images in, token maps out:
// [t, S, S, 3] normalized channels-last images -> [t, g*g, d], g = S / P, row-major grid.
#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <vector>

#include "core/tensor.hpp"
#include "kernels/conv.hpp"
#include "nets/layers.hpp"
#include "weights/loader.hpp"

namespace nemo::nets {

class Backbone {
public:
    // Reads `backbone.*` and `backbone_out.*`; width, depth, patch size and the position
    // grid come from the tensors, heads = width / 64 (true of every DINOv2 hub model).
    // `out_dim` is the config's backbone_out_dim. Shape problems are recorded in the
    // loader; an unsupported variant (SwiGLU FFN, register tokens) throws at once.
    // The position embedding for `image_size` is resized here and cached.
    static Backbone load(weights::Loader& loader, int64_t out_dim, int64_t image_size);

    int64_t width() const { return dim_; }        // ViT width D
    int64_t out_dim() const { return out_dim_; }  // width after backbone_out
    int64_t patch_size() const { return patch_; }
    int64_t depth() const { return int64_t(blocks_.size()); }
    int heads() const { return heads_; }

    // [1 + g*g, D]: class slot unchanged, the grid resized to g x g (bicubic A = -0.75,
    // scale factor (g + 0.1) / grid as DINOv2 calls it). Cached per g; thread-safe.
    Tensor pos_embed(int64_t g) const;
    // [t, S, S, 3] -> ViT tokens after the final norm, class token dropped: [t, g*g, D].
    Tensor vit_tokens(const Tensor& images) const;
    // [t, g*g, D] -> [t, g*g, out_dim]; returns `tokens` itself when the widths match.
    Tensor project(const Tensor& tokens, int64_t g) const;
    // Both: [t, S, S, 3] -> [t, g*g, out_dim].
    Tensor forward(const Tensor& images) const;
    // Floating-point operations of forward() on t images of side S (multiply-add = 2).
    double flops(int64_t t, int64_t image_size) const;

private:
    struct Block {
        LayerNorm norm1, norm2;
        Linear qkv, proj, fc1, fc2;  // proj and fc2 carry the LayerScale gamma (folded)
    };
    struct PosCache {
        std::mutex mutex;
        std::map<int64_t, Tensor> by_grid;
    };

    kernels::PackedConv patch_embed_;
    Tensor cls_token_;  // [D]
    Tensor pos_embed_;  // [1 + grid*grid, D] as trained
    std::vector<Block> blocks_;
    LayerNorm norm_;
    std::array<kernels::PackedConv, 3> out_conv_;  // BatchNorm folded; empty when identity
    std::shared_ptr<PosCache> pos_cache_;
    int64_t dim_ = 0, out_dim_ = 0, patch_ = 0, grid_ = 0, mlp_ = 0;
    int heads_ = 0;
};

}  // namespace nemo::nets
