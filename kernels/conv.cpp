// Convolutions as GEMMs over kernels::linear (NHWC, weights packed once):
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

namespace nemo::kernels {

namespace {

// Per-thread im2col chunk bound.
constexpr int64_t kPatchFloats = int64_t(1) << 20;  // 4 MB
// Bound of the transposed convolution's product buffer (a tile of input rows).
constexpr int64_t kScratchFloats = int64_t(2) << 20;  // 8 MB

int64_t div_up(int64_t a, int64_t b) { return (a + b - 1) / b; }

float* scratch(int64_t floats) {
    thread_local std::vector<float> buf;
    if (int64_t(buf.size()) < floats) buf.resize(size_t(floats));
    return buf.data();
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
                            int kh, int kw, Precision precision) {
    NEMO_CHECK(cout > 0 && cin > 0 && kh > 0 && kw > 0, "PackedConv::pack: bad shape [", cout,
               ", ", cin, ", ", kh, ", ", kw, "]");
    const int64_t k = int64_t(kh) * kw * cin;
    std::vector<float> w(size_t(cout * k));
    for (int64_t o = 0; o < cout; ++o)
        for (int64_t i = 0; i < cin; ++i)
            for (int y = 0; y < kh; ++y)
                for (int x = 0; x < kw; ++x)
                    w[size_t(o * k + (int64_t(y) * kw + x) * cin + i)] =
                        w_oihw[((o * cin + i) * kh + y) * kw + x];
    PackedConv c;
    c.cout_ = cout;
    c.cin_ = cin;
    c.kh_ = kh;
    c.kw_ = kw;
    c.w_ = PackedWeights::pack(w.data(), cout, k, precision);
    if (bias) c.bias_.assign(bias, bias + cout);
    return c;
}

void conv2d(const float* x, int64_t n, int64_t h, int64_t w, const PackedConv& conv,
            int stride, int pad, float* y, Epilogue ep, const float* residual) {
    const int kh = conv.kh(), kw = conv.kw();
    const int64_t cin = conv.cin(), cout = conv.cout();
    NEMO_CHECK(cout > 0, "conv2d: weights not packed");
    NEMO_CHECK(stride > 0 && pad >= 0, "conv2d: stride ", stride, " pad ", pad);
    NEMO_CHECK(n > 0 && h + 2 * pad >= kh && w + 2 * pad >= kw, "conv2d: input [", n, ", ", h,
               ", ", w, ", ", cin, "] too small for a ", kh, "x", kw, " kernel with pad ", pad);
    const int64_t ho = conv_out_size(h, kh, stride, pad), wo = conv_out_size(w, kw, stride, pad);

    if (kh == 1 && kw == 1 && stride == 1 && pad == 0) {
        linear(x, n * h * w, cin, conv.weights(), conv.bias(), y, cout, ep, residual, cout);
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
    const PackedWeights& wt = conv.weights();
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
            auto* patches = reinterpret_cast<uint16_t*>(scratch(div_up(chunk * ld, 2)));
            im2col(xr.data(), p0, np, patches, ld);
            linear_bf16(patches, np, ld, wt, conv.bias(), y + p0 * cout, cout, ep,
                        residual ? residual + p0 * cout : nullptr, cout);
        }
        return;
    }
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t c = 0; c < chunks; ++c) {
        const int64_t p0 = c * chunk, np = std::min(chunk, pixels - p0);
        if (np <= 0) continue;
        float* patches = scratch(chunk * k);
        im2col(x, p0, np, patches, k);
        linear(patches, np, k, wt, conv.bias(), y + p0 * cout, cout, ep,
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
    float* prod = scratch(tile_rows * w * blk);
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

void PackedConv::store(PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {cout_, cin_, kh_, kw_, bias_.empty() ? 0 : 1});
    sink.weights(key + "@w", w_);
    if (!bias_.empty()) sink.floats(key + "@bias", bias_);
}

PackedConv PackedConv::restore(const PackSource& source, const std::string& key) {
    const auto d = source.ints(key + "@dims", 5);
    expect_dims(d[0] > 0 && d[1] > 0 && d[2] > 0 && d[3] > 0 && d[2] <= 64 && d[3] <= 64 &&
                    (d[4] == 0 || d[4] == 1),
                key, d);
    PackedConv c;
    c.cout_ = d[0];
    c.cin_ = d[1];
    c.kh_ = int(d[2]);
    c.kw_ = int(d[3]);
    c.w_ = source.weights(key + "@w");
    expect_shape(c.w_, c.cout_, d[2] * d[3] * c.cin_, key + "@w");
    if (d[4]) c.bias_ = source.floats(key + "@bias", c.cout_);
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
