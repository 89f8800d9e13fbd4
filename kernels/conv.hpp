#pragma once
// Convolutions on NHWC activations ([n, h, w, c] row-major: a token map [g*g, d] is
// already one NHWC image). Weights come in PyTorch layouts and are packed once at load.
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "kernels/gemm.hpp"

namespace nemo::kernels {

class PackSink;
class PackSource;

// Folds an eval-mode BatchNorm that follows a convolution into its weights and bias:
// w[o,...] *= g[o] / sqrt(var[o] + eps); b[o] = (b[o] - mean[o]) * that + beta[o].
// w is [cout, per_out] (per_out = cin*kh*kw); bias must hold cout values (zeros if none).
void fold_batchnorm(float* w, float* bias, int64_t cout, int64_t per_out, const float* gamma,
                    const float* beta, const float* mean, const float* var, float eps);

class Winograd3x3;

// What a convolution does besides its weights, fixed when it is packed so that the pack
// picks the algorithm (as ncnn's Convolution does in create_pipeline): zero padding, no
// dilation, no groups; `act` follows the bias.
struct ConvParams {
    int stride = 1;
    int pad = 0;
    Epilogue act = Epilogue::none;
};

// Conv2d weights [cout, cin, kh, kw] (torch layout) with optional bias, packed for the
// algorithm that suits them: 3x3 / stride 1 / pad 1 with no activation or ReLU (the ones
// its output loop applies) by Winograd F(4x4, 3x3) (4x fewer multiply-adds, kernels/
// winograd.hpp), every other one as im2col + GEMM (a 1x1 / stride 1 / pad 0 as one GEMM).
class PackedConv {
public:
    PackedConv() = default;
    static PackedConv pack(const float* w_oihw, const float* bias, int64_t cout, int64_t cin,
                           int kh, int kw, ConvParams params = {},
                           Precision precision = Precision::f32);
    int64_t cout() const { return cout_; }
    int64_t cin() const { return cin_; }
    int kh() const { return kh_; }
    int kw() const { return kw_; }
    const ConvParams& params() const { return params_; }
    bool has_bias() const { return has_bias_; }
    bool winograd() const { return winograd_ != nullptr; }
    // Output size for an input of h x w (conv_out_size per axis).
    int64_t out_h(int64_t h) const;
    int64_t out_w(int64_t w) const;
    // Floating-point operations of conv2d on [n, h, w, cin] (multiply-add = 2).
    double flops(int64_t n, int64_t h, int64_t w) const;
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(PackSink& sink, const std::string& key) const;
    static PackedConv restore(const PackSource& source, const std::string& key);

private:
    friend void conv2d(const float*, int64_t, int64_t, int64_t, const PackedConv&, float*,
                       const float*, bool);
    int64_t cout_ = 0, cin_ = 0;
    int kh_ = 0, kw_ = 0;
    ConvParams params_;
    bool has_bias_ = false;
    PackedWeights w_;  // im2col: [cout, kh*kw*cin], (ky, kx, ci) order to match NHWC patches
    std::vector<float> bias_;
    std::shared_ptr<const Winograd3x3> winograd_;  // instead of w_ and bias_
};

// Output size along one axis; 0 when the kernel does not fit into the padded input.
inline int64_t conv_out_size(int64_t in, int k, int stride, int pad) {
    const int64_t span = in + 2 * pad - k;
    return span < 0 ? 0 : span / stride + 1;
}

// y[n, ho, wo, cout] = act(conv(relu_input ? relu(x) : x) + bias) (+ residual, same shape
// as y; y must not alias x). Covers 1x1, 3x3 s1/s2 and the patch embedding.
void conv2d(const float* x, int64_t n, int64_t h, int64_t w, const PackedConv& conv, float* y,
            const float* residual = nullptr, bool relu_input = false);

// ConvTranspose2d with kernel == stride == k, no padding: weights [cin, cout, k, k]
// (torch layout). Each input pixel maps to its own k x k output block:
// y[n, h*k, w*k, cout].
class PackedConvTranspose {
public:
    PackedConvTranspose() = default;
    static PackedConvTranspose pack(const float* w_iohw, const float* bias, int64_t cin,
                                    int64_t cout, int k, Precision precision = Precision::f32);
    int64_t cin() const { return cin_; }
    int64_t cout() const { return cout_; }
    int k() const { return k_; }
    const float* bias() const { return bias_.empty() ? nullptr : bias_.data(); }
    const PackedWeights& weights() const { return w_; }
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(PackSink& sink, const std::string& key) const;
    static PackedConvTranspose restore(const PackSource& source, const std::string& key);

private:
    int64_t cin_ = 0, cout_ = 0;
    int k_ = 0;
    PackedWeights w_;  // [(ky, kx, co), cin]
    std::vector<float> bias_;
};

void conv_transpose(const float* x, int64_t n, int64_t h, int64_t w,
                    const PackedConvTranspose& conv, float* y);

// One term of phase_scatter_add: output pixel (s*i + py, s*j + px) receives input pixel
// (i + di, j + dj)'s channels [k*c, (k+1)*c) of t, k being the term's index.
struct PhaseTerm {
    int di, dj, py, px;
};

// The output side of a stride-s upsampling operator whose output phases each read a few
// input neighbours (a ConvTranspose(k = s) followed by a conv, say), after one GEMM has
// mapped every input pixel to all its terms: t [h, w, terms * c] -> y [s*h, s*w, c] =
// bias + the sum, in term order, of every term whose source pixel lies inside the input
// (outside: zero padding, no term). bias [c] or null (zeros).
void phase_scatter_add(const float* t, int64_t h, int64_t w, int64_t c, int s,
                       std::span<const PhaseTerm> terms, const float* bias, float* y);

}  // namespace nemo::kernels
