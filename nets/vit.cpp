#include "nets/vit.hpp"

#include <cmath>
#include <cstring>

#include "core/error.hpp"
#include "kernels/attention.hpp"
#include "kernels/resample.hpp"

namespace nemo::nets {
namespace {

constexpr float kVitNormEps = 1e-6f;      // DINOv2 LayerNorm
constexpr float kBatchNormEps = 1e-5f;    // torch BatchNorm2d default
constexpr int64_t kHeadDim = 64;          // every DINOv2 hub model: heads = D / 64

// A Linear whose output is multiplied by LayerScale gamma: rows of W and b scaled once.
Linear load_scaled_linear(weights::Loader& loader, const std::string& prefix,
                          const std::string& gamma_name, int64_t out, int64_t in) {
    Linear l = loader.packed<Linear>(prefix, [&] {
        Tensor w = loader.take_view(prefix + ".weight", {out, in}).clone();
        Tensor b = loader.take(prefix + ".bias", {out}).clone();
        const Tensor g = loader.take(gamma_name, {out});
        for (int64_t o = 0; o < out; ++o) {
            const float s = g.data()[o];
            for (int64_t i = 0; i < in; ++i) w.data()[o * in + i] *= s;
            b.data()[o] *= s;
        }
        return Linear::from(w, b, false, loader.precision());
    });
    NEMO_CHECK(l.out == out && l.in == in, loader.file().path(), ": packed layer ", prefix, " is [",
               l.out, ", ", l.in, "], expected [", out, ", ", in, "]");
    return l;
}

// backbone_out's convs: 3x3, stride 1, pad 1, each followed by (BatchNorm and) a LeakyReLU.
constexpr kernels::ConvParams kOutConv{1, 1, kernels::Epilogue::leaky_relu};

// conv3x3 + BatchNorm (eval) folded into one conv: `backbone_out.out_conv.{conv, conv+1}`.
kernels::PackedConv load_conv_bn(weights::Loader& loader, int conv_index, int64_t cin,
                                 int64_t& cout) {
    const std::string c = "backbone_out.out_conv." + std::to_string(conv_index);
    const std::string n = "backbone_out.out_conv." + std::to_string(conv_index + 1);
    const int64_t expected = cout;
    auto conv = loader.packed<kernels::PackedConv>(c, [&] {
        Tensor w = loader.take_view(c + ".weight", {expected, cin, 3, 3}).clone();
        const int64_t co = w.size(0);
        Tensor b = loader.take(c + ".bias", {co}).clone();
        const Tensor gamma = loader.take(n + ".weight", {co});
        const Tensor beta = loader.take(n + ".bias", {co});
        const Tensor mean = loader.take(n + ".running_mean", {co});
        const Tensor var = loader.take(n + ".running_var", {co});
        if (loader.contains(n + ".num_batches_tracked")) loader.ignore(n + ".num_batches_tracked");
        kernels::fold_batchnorm(w.data(), b.data(), co, cin * 9, gamma.data(), beta.data(),
                                mean.data(), var.data(), kBatchNormEps);
        return kernels::PackedConv::pack(w.data(), b.data(), co, cin, 3, 3, kOutConv,
                                         loader.precision());
    });
    cout = conv.cout();
    NEMO_CHECK(conv.cin() == cin && conv.kh() == 3 && conv.kw() == 3 &&
                   conv.params().stride == kOutConv.stride && conv.params().pad == kOutConv.pad &&
                   conv.params().act == kOutConv.act && (expected < 0 || cout == expected),
               loader.file().path(), ": packed conv ", c, " does not match [", expected, ", ",
               cin, ", 3, 3]");
    return conv;
}

}  // namespace

Backbone Backbone::load(weights::Loader& loader, int64_t out_dim, int64_t image_size) {
    const auto& file = loader.file();
    // Variants this engine does not run are refused by the tensor that reveals them.
    if (loader.contains("backbone.register_tokens"))
        fail(file.path(), ": tensor backbone.register_tokens: DINOv2 with register tokens "
             "is unsupported (vits14/vitb14/vitl14 without registers are)");
    if (loader.contains("backbone.blocks.0.mlp.w12.weight"))
        fail(file.path(), ": tensor backbone.blocks.0.mlp.w12.weight: the SwiGLU FFN "
             "(vitg14) is unsupported (vits14/vitb14/vitl14 are)");

    Backbone bb;
    bb.pos_cache_ = std::make_shared<PosCache>();
    bb.out_dim_ = out_dim;
    const Tensor cls = loader.take("backbone.cls_token", {1, 1, -1});
    bb.dim_ = cls.size(2);
    const int64_t D = bb.dim_;
    bb.cls_token_ = cls.reshape({D});
    NEMO_CHECK(D % kHeadDim == 0, file.path(), ": tensor backbone.cls_token: width ", D,
               " is not a multiple of the head size ", kHeadDim);
    bb.heads_ = int(D / kHeadDim);

    bb.patch_embed_ = loader.packed<kernels::PackedConv>("backbone.patch_embed.proj", [&] {
        const Tensor pw = loader.take_view("backbone.patch_embed.proj.weight", {D, 3, -1, -1});
        const Tensor pb = loader.take("backbone.patch_embed.proj.bias", {D});
        // The patch embedding is a conv whose stride is its size.
        return kernels::PackedConv::pack(pw.data(), pb.data(), D, 3, int(pw.size(2)),
                                         int(pw.size(3)), {int(pw.size(2)), 0},
                                         loader.precision());
    });
    bb.patch_ = bb.patch_embed_.kh();
    NEMO_CHECK(bb.patch_embed_.kw() == bb.patch_ && bb.patch_embed_.cout() == D &&
                   bb.patch_embed_.cin() == 3 && bb.patch_embed_.params().stride == bb.patch_ &&
                   bb.patch_embed_.params().pad == 0 &&
                   bb.patch_embed_.params().act == kernels::Epilogue::none,
               file.path(), ": tensor backbone.patch_embed.proj.weight: expected [", D,
               ", 3, P, P], got [", bb.patch_embed_.cout(), ", ", bb.patch_embed_.cin(), ", ",
               bb.patch_embed_.kh(), ", ", bb.patch_embed_.kw(), "]");

    bb.pos_embed_ = loader.take("backbone.pos_embed", {1, -1, D}).reshape({-1, D});
    const int64_t slots = bb.pos_embed_.size(0) - 1;
    bb.grid_ = int64_t(std::llround(std::sqrt(double(slots))));
    NEMO_CHECK(bb.grid_ * bb.grid_ == slots, file.path(), ": tensor backbone.pos_embed: ",
               slots, " patch slots are not a square grid");
    if (loader.contains("backbone.mask_token")) loader.ignore("backbone.mask_token");

    const int depth = loader.count_indexed("backbone.blocks.");
    NEMO_CHECK(depth > 0, file.path(), ": no tensors backbone.blocks.0.*");
    for (int i = 0; i < depth; ++i) {
        const std::string p = "backbone.blocks." + std::to_string(i) + ".";
        Block b;
        b.norm1 = LayerNorm::load(loader, p + "norm1", kVitNormEps, D);
        b.norm2 = LayerNorm::load(loader, p + "norm2", kVitNormEps, D);
        b.qkv = Linear::load(loader, p + "attn.qkv", 3 * D, D);
        b.proj = load_scaled_linear(loader, p + "attn.proj", p + "ls1.gamma", D, D);
        b.fc1 = Linear::load(loader, p + "mlp.fc1", i == 0 ? -1 : bb.mlp_, D);
        bb.mlp_ = b.fc1.out;  // the FFN width, from block 0
        b.fc2 = load_scaled_linear(loader, p + "mlp.fc2", p + "ls2.gamma", D, bb.mlp_);
        bb.blocks_.push_back(std::move(b));
    }
    bb.norm_ = LayerNorm::load(loader, "backbone.norm", kVitNormEps, D);

    const bool has_out = loader.has_prefix("backbone_out.");
    if (D != out_dim) {
        NEMO_CHECK(has_out, file.path(), ": backbone width ", D, " differs from backbone_out_dim ",
                   out_dim, " but there are no backbone_out.out_conv.* tensors");
        int64_t mid = -1, out = out_dim, out2 = out_dim;
        bb.out_conv_[0] = load_conv_bn(loader, 0, D, mid);
        bb.out_conv_[1] = load_conv_bn(loader, 3, mid, out);
        bb.out_conv_[2] = load_conv_bn(loader, 6, out, out2);
    }
    NEMO_CHECK(image_size % bb.patch_ == 0, file.path(), ": image size ", image_size,
               " is not a multiple of the patch size ", bb.patch_);
    bb.pos_embed(image_size / bb.patch_);  // resize once at load
    return bb;
}

Tensor Backbone::pos_embed(int64_t g) const {
    if (g == grid_) return pos_embed_;  // DINOv2 skips the interpolation at the trained size
    NEMO_CHECK(g > 0, "backbone: bad token grid ", g);
    std::lock_guard<std::mutex> lock(pos_cache_->mutex);
    auto it = pos_cache_->by_grid.find(g);
    if (it != pos_cache_->by_grid.end()) return it->second;
    // DINOv2 passes scale_factor = (g + 0.1) / grid, not a size; torch then takes
    // floor(grid * scale) as the output size and 1 / scale for the coordinates.
    const double scale = (double(g) + 0.1) / double(grid_);
    NEMO_CHECK(int64_t(std::floor(double(grid_) * scale)) == g, "backbone: position grid ",
               grid_, " cannot be resized to ", g);
    Tensor out = Tensor::empty({1 + g * g, dim_});
    std::memcpy(out.data(), pos_embed_.data(), size_t(dim_) * sizeof(float));
    kernels::resize_bicubic_scale(pos_embed_.data() + dim_, grid_, grid_, dim_, scale, scale, g,
                                  g, out.data() + dim_);
    pos_cache_->by_grid.emplace(g, out);
    return out;
}

Tensor Backbone::vit_tokens(const Tensor& images) const {
    NEMO_CHECK(images.dim() == 4 && images.size(1) == images.size(2) && images.size(3) == 3,
               "backbone: images must be [t, S, S, 3], got ", images.shape_str());
    const int64_t t = images.size(0), S = images.size(1);
    NEMO_CHECK(S % patch_ == 0, "backbone: image side ", S, " is not a multiple of the patch ",
               patch_);
    const int64_t g = S / patch_, N = 1 + g * g, D = dim_, rows = t * N;
    const Tensor pos = pos_embed(g);

    // Patch embedding, then [cls; patches] + pos per image.
    Tensor patches = Tensor::empty({t, g * g, D});
    kernels::conv2d(images.data(), t, S, S, patch_embed_, patches.data());
    Tensor x = Tensor::empty({rows, D});
    for (int64_t i = 0; i < t; ++i) {
        float* xi = x.data() + i * N * D;
        const float* pi = patches.data() + i * g * g * D;
        for (int64_t c = 0; c < D; ++c) xi[c] = cls_token_.data()[c] + pos.data()[c];
        for (int64_t j = D; j < N * D; ++j) xi[j] = pi[j - D] + pos.data()[j];
    }

    // Where the products take rows from their producer (int8, and bf16 on a CPU with bf16
    // dot products), the norms quantize or round their rows for the next product in the same
    // pass, and fc1's GELU rows reach fc2 in that form, never as floats.
    const kernels::Precision form = blocks_.front().qkv.rows_form();
    const bool fused = form != kernels::Precision::f32;
    Tensor h, ffn;
    kernels::QuantizedRows hq, ffq;
    if (fused) {
        hq = kernels::QuantizedRows(rows, D, form);
        ffq = kernels::QuantizedRows(rows, mlp_, form);
    } else {
        h = Tensor::empty({rows, D});
        ffn = Tensor::empty({rows, mlp_});
    }
    Tensor qkv = Tensor::empty({rows, 3 * D});
    Tensor att = Tensor::empty({rows, D});
    const float scale = 1.0f / std::sqrt(float(kHeadDim));
    for (const Block& b : blocks_) {
        if (fused) {
            b.norm1.forward(x.data(), D, rows, nullptr, 0, hq);
            b.qkv.forward(hq, qkv.data(), 3 * D);
        } else {
            b.norm1.forward(x.data(), D, rows, h.data(), D);
            b.qkv.forward(h.data(), rows, D, qkv.data(), 3 * D);
        }
        for (int64_t i = 0; i < t; ++i) {
            const float* q = qkv.data() + i * N * 3 * D;
            // The products follow the precision of the block's projections.
            kernels::attention({q, 3 * D}, {q + D, 3 * D}, {q + 2 * D, 3 * D}, N, N, heads_,
                               int(kHeadDim), scale, {att.data() + i * N * D, D}, nullptr,
                               b.qkv.packed.precision());
        }
        b.proj.forward(att.data(), rows, D, x.data(), D, kernels::Epilogue::none, x.data(), D);
        if (fused) {
            b.norm2.forward(x.data(), D, rows, nullptr, 0, hq);
            b.fc1.forward(hq, kernels::Epilogue::gelu, ffq);
            b.fc2.forward(ffq, x.data(), D, kernels::Epilogue::none, x.data(), D);
        } else {
            b.norm2.forward(x.data(), D, rows, h.data(), D);
            b.fc1.forward(h.data(), rows, D, ffn.data(), mlp_, kernels::Epilogue::gelu);
            b.fc2.forward(ffn.data(), rows, mlp_, x.data(), D, kernels::Epilogue::none, x.data(), D);
        }
    }
    Tensor out = Tensor::empty({t, g * g, D});
    for (int64_t i = 0; i < t; ++i)
        norm_.forward(x.data() + (i * N + 1) * D, D, g * g, out.data() + i * g * g * D, D);
    return out;
}

Tensor Backbone::project(const Tensor& tokens, int64_t g) const {
    NEMO_CHECK(tokens.dim() == 3 && tokens.size(1) == g * g && tokens.size(2) == dim_,
               "backbone_out: tokens must be [t, ", g * g, ", ", dim_, "], got ",
               tokens.shape_str());
    if (out_conv_[0].cout() == 0) return tokens;
    const int64_t t = tokens.size(0);
    Tensor x = tokens;
    for (const auto& conv : out_conv_) {
        Tensor y = Tensor::empty({t, g * g, conv.cout()});
        kernels::conv2d(x.data(), t, g, g, conv, y.data());
        x = y;
    }
    return x;
}

Tensor Backbone::forward(const Tensor& images) const {
    NEMO_CHECK(images.dim() == 4, "backbone: images must be [t, S, S, 3], got ",
               images.shape_str());
    return project(vit_tokens(images), images.size(1) / patch_);
}

double Backbone::flops(int64_t t, int64_t image_size) const {
    const double g = double(image_size / patch_), N = 1 + g * g, D = double(dim_);
    double f = 2.0 * g * g * D * 3.0 * double(patch_ * patch_);
    f += double(depth()) * (2.0 * N * D * (3 * D + D + 2 * double(mlp_)) + 4.0 * N * N * D);
    for (const auto& conv : out_conv_)
        f += 2.0 * g * g * 9.0 * double(conv.cin()) * double(conv.cout());
    return double(t) * f;
}

}  // namespace nemo::nets
