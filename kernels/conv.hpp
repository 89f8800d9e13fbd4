#pragma once
// Convolutions on NHWC activations ([n, h, w, c] row-major: a token map [g*g, d] is
// already one NHWC image). Weights come in PyTorch layouts and are packed once at load.
#include <cstdint>
#include <string>

#include "kernels/gemm.hpp"

namespace nemo::kernels {

class PackSink;
class PackSource;

// Folds an eval-mode BatchNorm that follows a convolution into its weights and bias:
// w[o,...] *= g[o] / sqrt(var[o] + eps); b[o] = (b[o] - mean[o]) * that + beta[o].
// w is [cout, per_out] (per_out = cin*kh*kw); bias must hold cout values (zeros if none).
void fold_batchnorm(float* w, float* bias, int64_t cout, int64_t per_out, const float* gamma,
                    const float* beta, const float* mean, const float* var, float eps);

// Conv2d weights [cout, cin, kh, kw] (torch layout) with optional bias.
class PackedConv {
public:
    PackedConv() = default;
    static PackedConv pack(const float* w_oihw, const float* bias, int64_t cout, int64_t cin,
                           int kh, int kw, Precision precision = Precision::f32);
    int64_t cout() const { return cout_; }
    int64_t cin() const { return cin_; }
    int kh() const { return kh_; }
    int kw() const { return kw_; }
    const float* bias() const { return bias_.empty() ? nullptr : bias_.data(); }
    const PackedWeights& weights() const { return w_; }
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(PackSink& sink, const std::string& key) const;
    static PackedConv restore(const PackSource& source, const std::string& key);

private:
    int64_t cout_ = 0, cin_ = 0;
    int kh_ = 0, kw_ = 0;
    PackedWeights w_;  // [cout, kh*kw*cin], (ky, kx, ci) order to match NHWC patches
    std::vector<float> bias_;
};

// Output size along one axis; 0 when the kernel does not fit into the padded input.
inline int64_t conv_out_size(int64_t in, int k, int stride, int pad) {
    const int64_t span = in + 2 * pad - k;
    return span < 0 ? 0 : span / stride + 1;
}

// y[n, ho, wo, cout] = epilogue(conv(x) + bias) (+ residual, same shape as y).
// Zero padding, no dilation, no groups. Covers 1x1, 3x3 s1/s2 and the patch embedding.
void conv2d(const float* x, int64_t n, int64_t h, int64_t w, const PackedConv& conv,
            int stride, int pad, float* y, Epilogue ep = Epilogue::none,
            const float* residual = nullptr);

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

}  // namespace nemo::kernels
