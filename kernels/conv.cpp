// Convolutions as GEMMs over kernels::linear (NHWC, weights packed once):
//   conv2d 3x3/s1/p1 (no activation or ReLU): Winograd F(4x4, 3x3), kernels/winograd.cpp.
//   conv2d 1x1/s1/p0: the image already is the [pixels, cin] matrix, one linear.
//   other conv2d: im2col of a chunk of output pixels into a bounded per-thread buffer,
//                 then one linear per chunk (patch rows in (ky, kx, ci) order, like the
//                 weights); 3x3 s1/s2 and the patch embedding all take this path.
//   conv_transpose (k == stride): one linear per tile of input pixels to [(ky, kx, co)],
//                 then each (pixel, ky) run of k*cout values is copied to its output row.
#include "kernels/conv.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <type_traits>

#include <omp.h>

#include "core/error.hpp"
#include "kernels/microkernels.hpp"
#include "kernels/packed_io.hpp"
#include "kernels/scratch.hpp"
#include "kernels/winograd.hpp"

namespace nemo::kernels {

namespace {

// Per-thread im2col chunk bound.
constexpr int64_t kPatchFloats = int64_t(1) << 20;  // 4 MB
// Bound of the transposed convolution's product buffer (a tile of input rows).
constexpr int64_t kScratchFloats = int64_t(2) << 20;  // 8 MB

int64_t div_up(int64_t a, int64_t b) { return (a + b - 1) / b; }

// Winograd F(4x4, 3x3): 4x fewer multiply-adds than direct, error within the bounds
// of the unit test and the golden stages.
constexpr int kWinogradTile = 4;

bool winograd_suits(int kh, int kw, const ConvParams& p) {
    return kh == 3 && kw == 3 && p.stride == 1 && p.pad == 1 &&
           (p.act == Epilogue::none || p.act == Epilogue::relu);
}

// Rows of `row_floats` each that fit the scratch budget (at least one).
int64_t rows_per_tile(int64_t row_floats) {
    return std::max<int64_t>(1, kScratchFloats / std::max<int64_t>(1, row_floats));
}

}  // namespace

void fold_batchnorm(float* w, float* bias, int64_t cout, int64_t per_out, const float* gamma,
                    const float* beta, const float* mean, const float* var, float eps) {
    for (int64_t o = 0; o < cout; ++o) {
        const double s = double(gamma[o]) / std::sqrt(double(var[o]) + double(eps));
        float* wo = w + o * per_out;
        for (int64_t i = 0; i < per_out; ++i) wo[i] = float(double(wo[i]) * s);
        bias[o] = float((double(bias[o]) - double(mean[o])) * s + double(beta[o]));
    }
}

PackedConv PackedConv::pack(const float* w_oihw, const float* bias, int64_t cout, int64_t cin,
                            int kh, int kw, ConvParams params, Precision precision) {
    NEMO_CHECK(cout > 0 && cin > 0 && kh > 0 && kw > 0, "PackedConv::pack: bad shape [", cout,
               ", ", cin, ", ", kh, ", ", kw, "]");
    NEMO_CHECK(params.stride > 0 && params.pad >= 0, "PackedConv::pack: stride ", params.stride,
               " pad ", params.pad);
    PackedConv c;
    c.cout_ = cout;
    c.cin_ = cin;
    c.kh_ = kh;
    c.kw_ = kw;
    c.params_ = params;
    c.has_bias_ = bias != nullptr;
    if (winograd_suits(kh, kw, params)) {
        c.winograd_ = std::make_shared<const Winograd3x3>(
            // Winograd's transformed tiles have no int8 form: float under int8.
            Winograd3x3::pack(w_oihw, bias, cout, cin, kWinogradTile, float_precision(precision)));
        return c;
    }
    const int64_t k = int64_t(kh) * kw * cin;
    std::vector<float> w(size_t(cout * k));
    for (int64_t o = 0; o < cout; ++o)
        for (int64_t i = 0; i < cin; ++i)
            for (int y = 0; y < kh; ++y)
                for (int x = 0; x < kw; ++x)
                    w[size_t(o * k + (int64_t(y) * kw + x) * cin + i)] =
                        w_oihw[((o * cin + i) * kh + y) * kw + x];
    c.w_ = PackedWeights::pack(w.data(), cout, k, precision);
    if (bias) c.bias_.assign(bias, bias + cout);
    return c;
}

int64_t PackedConv::out_h(int64_t h) const {
    return conv_out_size(h, kh_, params_.stride, params_.pad);
}

int64_t PackedConv::out_w(int64_t w) const {
    return conv_out_size(w, kw_, params_.stride, params_.pad);
}

double PackedConv::flops(int64_t n, int64_t h, int64_t w) const {
    if (winograd_) return winograd_->flops(n, h, w);
    return 2.0 * double(n * out_h(h) * out_w(w)) * double(cout_) * double(cin_ * kh_ * kw_);
}

void conv2d(const float* x, int64_t n, int64_t h, int64_t w, const PackedConv& conv, float* y,
            const float* residual, bool relu_input) {
    const int kh = conv.kh(), kw = conv.kw();
    const int stride = conv.params_.stride, pad = conv.params_.pad;
    const Epilogue ep = conv.params_.act;
    const int64_t cin = conv.cin(), cout = conv.cout();
    NEMO_CHECK(cout > 0, "conv2d: weights not packed");
    NEMO_CHECK(n > 0 && h > 0 && w > 0 && h + 2 * pad >= kh && w + 2 * pad >= kw,
               "conv2d: input [", n, ", ", h, ", ", w, ", ", cin, "] too small for a ", kh,
               "x", kw, " kernel with pad ", pad);
    if (conv.winograd_) {
        conv.winograd_->forward(x, n, h, w, y, ep, relu_input, residual);
        return;
    }
    std::vector<float> relu_x;  // the GEMM paths read relu(x) from a copy
    if (relu_input) {
        relu_x.resize(size_t(n * h * w * cin));
#pragma omp parallel for simd schedule(static)
        for (int64_t i = 0; i < n * h * w * cin; ++i) relu_x[size_t(i)] = std::max(x[i], 0.0f);
        x = relu_x.data();
    }
    const int64_t ho = conv.out_h(h), wo = conv.out_w(w);
    const PackedWeights& wt = conv.w_;
    const float* bias = conv.has_bias_ ? conv.bias_.data() : nullptr;

    if (kh == 1 && kw == 1 && stride == 1 && pad == 0) {
        linear(x, n * h * w, cin, wt, bias, y, cout, ep, residual, cout);
        return;
    }

    const int64_t k = int64_t(kh) * kw * cin;
    const int64_t pixels = n * ho * wo;
    // Patch rows [p0, p0 + np) of src (x, or x rounded to bf16) in (ky, kx, ci) order, row
    // stride ld, zeros where the kernel hangs over the border and in the padding past k; a
    // kx run inside the image is one contiguous NHWC copy.
    auto im2col = [&](const auto* src, int64_t p0, int64_t np, auto* dst, int64_t ld) {
        using T = std::remove_cv_t<std::remove_pointer_t<decltype(dst)>>;
        for (int64_t p = 0; p < np; ++p, dst += ld) {
            const int64_t q = p0 + p, ox = q % wo, oy = (q / wo) % ho, b = q / (wo * ho);
            const auto* img = src + b * h * w * cin;
            const int64_t x0 = ox * stride - pad;  // valid kx: [lo, hi)
            const int64_t lo = std::max<int64_t>(0, -x0), hi = std::min<int64_t>(kw, w - x0);
            T* d = dst;
            for (int ky = 0; ky < kh; ++ky, d += kw * cin) {
                const int64_t iy = oy * stride - pad + ky;
                if (iy < 0 || iy >= h || lo >= hi) {
                    std::fill_n(d, kw * cin, T(0));
                    continue;
                }
                std::fill_n(d, lo * cin, T(0));
                std::copy_n(img + (iy * w + x0 + lo) * cin, (hi - lo) * cin, d + lo * cin);
                std::fill_n(d + hi * cin, (kw - hi) * cin, T(0));
            }
            std::fill(dst + k, dst + ld, T(0));
        }
    };

    // The same number of pixel chunks per thread, each small enough for a per-thread
    // patch buffer; a thread builds its chunk's patches and multiplies them while they
    // are still in cache (linear() runs serially inside this parallel loop). Measured
    // faster than one parallel linear over all patches even for 64 or 256 pixels.
    const int64_t threads = omp_get_max_threads();
    const int64_t max_chunk = std::max<int64_t>(1, kPatchFloats / k);
    const int64_t chunks = threads * div_up(pixels, threads * max_chunk);
    const int64_t chunk = div_up(pixels, chunks);
    if (wt.precision() == Precision::bf16 && wt.bf16_storage() && bf16_dot_available()) {
        // bf16 arithmetic: x rounded once (not each of its kh * kw copies in the patches),
        // patches of half the bytes.
        const int64_t ld = (k + 1) / 2 * 2, in = n * h * w * cin;
        std::vector<uint16_t> xr(static_cast<size_t>(in));
        const auto round = detail::active_kernels().round_bf16;
        const int64_t block = 1 << 14;
#pragma omp parallel for schedule(static)
        for (int64_t i = 0; i < in; i += block)
            round(x + i, xr.data() + i, std::min(block, in - i));
#pragma omp parallel for schedule(dynamic, 1)
        for (int64_t c = 0; c < chunks; ++c) {
            const int64_t p0 = c * chunk, np = std::min(chunk, pixels - p0);
            if (np <= 0) continue;
            auto* patches = reinterpret_cast<uint16_t*>(
                scratch(Scratch::conv_patches, size_t(div_up(chunk * ld, 2))));
            im2col(xr.data(), p0, np, patches, ld);
            linear_bf16(patches, np, ld, wt, bias, y + p0 * cout, cout, ep,
                        residual ? residual + p0 * cout : nullptr, cout);
        }
        return;
    }
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t c = 0; c < chunks; ++c) {
        const int64_t p0 = c * chunk, np = std::min(chunk, pixels - p0);
        if (np <= 0) continue;
        float* patches = scratch(Scratch::conv_patches, size_t(chunk * k));
        im2col(x, p0, np, patches, k);
        linear(patches, np, k, wt, bias, y + p0 * cout, cout, ep,
               residual ? residual + p0 * cout : nullptr, cout);
    }
}

PackedConvTranspose PackedConvTranspose::pack(const float* w_iohw, const float* bias,
                                              int64_t cin, int64_t cout, int k,
                                              Precision precision) {
    NEMO_CHECK(cin > 0 && cout > 0 && k > 0, "PackedConvTranspose::pack: bad shape [", cin,
               ", ", cout, ", ", k, ", ", k, "]");
    const int64_t rows = int64_t(k) * k * cout;
    std::vector<float> w(size_t(rows * cin));
    for (int64_t i = 0; i < cin; ++i)
        for (int64_t o = 0; o < cout; ++o)
            for (int y = 0; y < k; ++y)
                for (int x = 0; x < k; ++x)
                    w[size_t(((int64_t(y) * k + x) * cout + o) * cin + i)] =
                        w_iohw[((i * cout + o) * k + y) * k + x];
    PackedConvTranspose c;
    c.cin_ = cin;
    c.cout_ = cout;
    c.k_ = k;
    c.w_ = PackedWeights::pack(w.data(), rows, cin, precision);
    if (bias) c.bias_.assign(bias, bias + cout);
    return c;
}

void conv_transpose(const float* x, int64_t n, int64_t h, int64_t w,
                    const PackedConvTranspose& conv, float* y) {
    const int64_t cin = conv.cin(), cout = conv.cout(), k = conv.k();
    NEMO_CHECK(cout > 0, "conv_transpose: weights not packed");
    NEMO_CHECK(n > 0 && h > 0 && w > 0, "conv_transpose: empty input [", n, ", ", h, ", ", w,
               ", ", cin, "]");
    const int64_t blk = k * k * cout;  // one input pixel's output block, (ky, kx, co)
    const int64_t run = k * cout;      // one (pixel, ky) row of the block
    const int64_t total_rows = n * h;  // input rows over all images
    const int64_t tile_rows = std::min(total_rows, rows_per_tile(w * blk));
    float* prod = scratch(Scratch::conv_product, size_t(tile_rows * w * blk));
    const float* bias = conv.bias();
    for (int64_t r0 = 0; r0 < total_rows; r0 += tile_rows) {
        const int64_t nr = std::min(tile_rows, total_rows - r0);
        linear(x + r0 * w * cin, nr * w, cin, conv.weights(), nullptr, prod, blk);
        // The bias is added while scattering: the same pass, no k*k-times repeated bias.
#pragma omp parallel for collapse(2) schedule(static)
        for (int64_t p = 0; p < nr * w; ++p)
            for (int64_t ky = 0; ky < k; ++ky) {
                const int64_t r = r0 + p / w, j = p % w;  // r = b*h + i
                const float* src = prod + p * blk + ky * run;
                float* dst = y + ((r * k + ky) * w * k + j * k) * cout;
                if (bias) {
                    for (int64_t kx = 0; kx < k; ++kx)
#pragma omp simd
                        for (int64_t o = 0; o < cout; ++o)
                            dst[kx * cout + o] = src[kx * cout + o] + bias[o];
                } else {
                    std::memcpy(dst, src, size_t(run) * sizeof(float));
                }
            }
    }
}

void phase_scatter_add(const float* t, int64_t h, int64_t w, int64_t c, int s,
                       std::span<const PhaseTerm> terms, const float* bias, float* y) {
    NEMO_CHECK(h > 0 && w > 0 && c > 0 && s > 0, "phase_scatter_add: bad shape [", h, ", ", w,
               ", ", c, "], stride ", s);
    const int64_t ho = h * s, wo = w * s, row = int64_t(terms.size()) * c;
#pragma omp parallel for schedule(static)
    for (int64_t oy = 0; oy < ho; ++oy) {
        const int64_t i = oy / s;
        const int py = int(oy % s);
        for (int64_t ox = 0; ox < wo; ++ox) {
            float* dst = y + (oy * wo + ox) * c;
            if (bias) std::memcpy(dst, bias, size_t(c) * sizeof(float));
            else std::fill_n(dst, c, 0.0f);
        }
        for (size_t k = 0; k < terms.size(); ++k) {
            const PhaseTerm& term = terms[k];
            const int64_t si = i + term.di;
            if (term.py != py || si < 0 || si >= h) continue;  // padding row: no term
            for (int64_t j = 0; j < w; ++j) {
                const int64_t sj = j + term.dj;
                if (sj < 0 || sj >= w) continue;
                const float* src = t + (si * w + sj) * row + int64_t(k) * c;
                float* dst = y + (oy * wo + j * s + term.px) * c;
                for (int64_t ch = 0; ch < c; ++ch) dst[ch] += src[ch];
            }
        }
    }
}

void PackedConv::store(PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {cout_, cin_, kh_, kw_, has_bias_ ? 1 : 0, params_.stride,
                              params_.pad, int64_t(params_.act)});
    if (winograd_) {
        winograd_->store(sink, key + "@winograd");
        return;
    }
    sink.weights(key + "@w", w_);
    if (has_bias_) sink.floats(key + "@bias", bias_);
}

PackedConv PackedConv::restore(const PackSource& source, const std::string& key) {
    const auto d = source.ints(key + "@dims", 8);
    expect_dims(d[0] > 0 && d[1] > 0 && d[2] > 0 && d[3] > 0 && d[2] <= 64 && d[3] <= 64 &&
                    (d[4] == 0 || d[4] == 1) && d[5] > 0 && d[5] <= 64 && d[6] >= 0 &&
                    d[6] <= 64 && d[7] >= int64_t(Epilogue::none) &&
                    d[7] <= int64_t(Epilogue::leaky_relu),
                key, d);
    PackedConv c;
    c.cout_ = d[0];
    c.cin_ = d[1];
    c.kh_ = int(d[2]);
    c.kw_ = int(d[3]);
    c.has_bias_ = d[4] == 1;
    c.params_ = {int(d[5]), int(d[6]), Epilogue(d[7])};
    if (winograd_suits(c.kh_, c.kw_, c.params_)) {
        auto wg = Winograd3x3::restore(source, key + "@winograd");
        expect_dims(wg.cout() == c.cout_ && wg.cin() == c.cin_, key + "@winograd",
                    {wg.cout(), wg.cin()});
        c.winograd_ = std::make_shared<const Winograd3x3>(std::move(wg));
        return c;
    }
    c.w_ = source.weights(key + "@w");
    expect_shape(c.w_, c.cout_, d[2] * d[3] * c.cin_, key + "@w");
    if (c.has_bias_) c.bias_ = source.floats(key + "@bias", c.cout_);
    return c;
}

void PackedConvTranspose::store(PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {cin_, cout_, k_, bias_.empty() ? 0 : 1});
    sink.weights(key + "@w", w_);
    if (!bias_.empty()) sink.floats(key + "@bias", bias_);
}

PackedConvTranspose PackedConvTranspose::restore(const PackSource& source,
                                                 const std::string& key) {
    const auto d = source.ints(key + "@dims", 4);
    expect_dims(d[0] > 0 && d[1] > 0 && d[2] > 0 && d[2] <= 64 && (d[3] == 0 || d[3] == 1),
                key, d);
    PackedConvTranspose c;
    c.cin_ = d[0];
    c.cout_ = d[1];
    c.k_ = int(d[2]);
    c.w_ = source.weights(key + "@w");
    expect_shape(c.w_, d[2] * d[2] * c.cout_, c.cin_, key + "@w");
    if (d[3]) c.bias_ = source.floats(key + "@bias", c.cout_);
    return c;
}

}  // namespace nemo::kernels
