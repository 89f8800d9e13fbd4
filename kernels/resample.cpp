// Resampling as two separable passes over NHWC maps: a horizontal pass into a scratch
// [h, out_w, c] map, then a vertical pass over whole rows (contiguous out_w*c floats).
// Each axis is described by taps (source index, weight) per output index, built to
// reproduce torch's float arithmetic: the same scale, source coordinate and weight
// formulas, and the same summation order (first tap times weight, then += the others).
#include "kernels/resample.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

#include "core/error.hpp"
#include "kernels/microkernels.hpp"

namespace nemo::kernels {

namespace {

// Fixed tap count per output index; unused trailing taps have weight 0 and repeat the
// last valid index, so they add exact zeros.
struct Taps {
    int64_t n = 0;  // taps per output
    std::vector<int64_t> idx;
    std::vector<float> w;
};

Taps taps_linear_align_corners(int64_t in, int64_t out) {
    Taps t{2, std::vector<int64_t>(size_t(2 * out)), std::vector<float>(size_t(2 * out))};
    // torch area_pixel_compute_scale(align_corners=True), in float.
    const float scale = out > 1 ? float(in - 1) / float(out - 1) : 0.0f;
    for (int64_t o = 0; o < out; ++o) {
        int64_t i0 = o, i1 = o;
        float l1 = 0.0f;
        if (in != out) {
            const float src = scale * float(o);
            i0 = int64_t(src);
            i1 = i0 + (i0 < in - 1 ? 1 : 0);
            l1 = src - float(i0);
        }
        t.idx[size_t(2 * o)] = i0;
        t.idx[size_t(2 * o + 1)] = i1;
        t.w[size_t(2 * o)] = 1.0f - l1;
        t.w[size_t(2 * o + 1)] = l1;
    }
    return t;
}

Taps taps_cubic_scale(int64_t in, int64_t out, double scale_factor) {
    constexpr float A = -0.75f;
    auto cc1 = [](float x) { return ((A + 2) * x - (A + 3)) * x * x + 1; };
    auto cc2 = [](float x) { return ((A * x - 5 * A) * x + 8 * A) * x - 4 * A; };
    Taps t{4, std::vector<int64_t>(size_t(4 * out)), std::vector<float>(size_t(4 * out))};
    // torch compute_scales_value: 1 / scale_factor in double, then float.
    const float scale = float(1.0 / scale_factor);
    for (int64_t o = 0; o < out; ++o) {
        const float src = scale * (float(o) + 0.5f) - 0.5f;
        const float fl = std::floor(src);
        const int64_t i = int64_t(fl);
        const float f = src - fl;
        const float g = 1.0f - f;  // torch evaluates the far taps at f + 1 and (1 - f) + 1
        const float w[4] = {cc2(f + 1.0f), cc1(f), cc1(g), cc2(g + 1.0f)};
        for (int j = 0; j < 4; ++j) {
            t.idx[size_t(4 * o + j)] = std::clamp<int64_t>(i - 1 + j, 0, in - 1);
            t.w[size_t(4 * o + j)] = w[j];
        }
    }
    return t;
}

// The cubic of PIL and torch's antialiased bicubic (a = -0.5, support 2).
double cubic_a_half(double x) {
    constexpr double a = -0.5;
    x = std::fabs(x);
    if (x < 1.0) return ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
    if (x < 2.0) return (((x - 5.0) * x + 8.0) * x - 4.0) * a;
    return 0.0;
}

// PIL / torch _upsample_bicubic2d_aa weights: cubic a = -0.5 stretched by the downscale
// factor, normalised to sum 1 per output.
Taps taps_cubic_antialias(int64_t in, int64_t out) {
    const auto filter = cubic_a_half;
    const float scale = float(in) / float(out);
    const float support = scale >= 1.0f ? 2.0f * scale : 2.0f;
    const float invscale = scale >= 1.0f ? 1.0f / scale : 1.0f;
    Taps t;
    t.n = int64_t(std::ceil(support)) * 2 + 1;
    t.idx.assign(size_t(t.n * out), 0);
    t.w.assign(size_t(t.n * out), 0.0f);
    for (int64_t o = 0; o < out; ++o) {
        const float center = scale * (float(o) + 0.5f);
        const int64_t lo = std::max<int64_t>(int64_t(center - support + 0.5f), 0);
        const int64_t size =
            std::min<int64_t>(std::min<int64_t>(int64_t(center + support + 0.5f), in) - lo, t.n);
        float* w = t.w.data() + o * t.n;
        int64_t* idx = t.idx.data() + o * t.n;
        float total = 0.0f;
        for (int64_t j = 0; j < size; ++j) {
            w[j] = float(filter((double(j + lo) - double(center) + 0.5) * double(invscale)));
            total += w[j];
        }
        for (int64_t j = 0; j < t.n; ++j) {
            idx[j] = lo + std::min(j, std::max<int64_t>(size - 1, 0));
            if (j < size && total != 0.0f) w[j] /= total;
        }
    }
    return t;
}

// Pillow's taps (precompute_coeffs + normalize_coeffs_8bpc): the float ones above, but
// with the centre and scale in double, each output's taps starting at lo[o], count[o] of
// them, and the weights rounded half away from zero to kPilBits fractional bits.
constexpr int kPilBits = 22;  // Pillow's PRECISION_BITS: 32 - 8 bits of value - 2 of headroom
struct PilTaps {
    int64_t n = 0;  // stride of k per output
    std::vector<int64_t> lo, count;
    std::vector<int32_t> k;
};

PilTaps taps_pil_bicubic(int64_t in, int64_t out) {
    const double scale = double(float(in)) / double(out);  // Pillow's box edges are floats
    const double filterscale = std::max(scale, 1.0);
    const double support = 2.0 * filterscale, inv = 1.0 / filterscale;
    PilTaps t;
    t.n = int64_t(std::ceil(support)) * 2 + 1;
    t.lo.resize(size_t(out));
    t.count.resize(size_t(out));
    t.k.assign(size_t(t.n * out), 0);
    std::vector<double> w(size_t(t.n));
    for (int64_t o = 0; o < out; ++o) {
        const double center = (double(o) + 0.5) * scale;
        const int64_t lo = std::max<int64_t>(int64_t(center - support + 0.5), 0);
        const int64_t count = std::min<int64_t>(int64_t(center + support + 0.5), in) - lo;
        double total = 0.0;
        for (int64_t j = 0; j < count; ++j) {
            w[size_t(j)] = cubic_a_half((double(j + lo) - center + 0.5) * inv);
            total += w[size_t(j)];
        }
        int32_t* k = t.k.data() + o * t.n;
        for (int64_t j = 0; j < count; ++j) {
            const double v = (total != 0.0 ? w[size_t(j)] / total : w[size_t(j)]) * (1 << kPilBits);
            k[j] = int32_t(v < 0 ? v - 0.5 : v + 0.5);
        }
        t.lo[size_t(o)] = lo;
        t.count[size_t(o)] = count;
    }
    return t;
}

// Pillow's accumulator: starts at one half, kPilBits fractional bits, clamped to 0..255.
inline uint8_t pil_clip8(int64_t acc) {
    return uint8_t(std::clamp<int64_t>(acc >> kPilBits, 0, 255));
}

void pil_horizontal(const uint8_t* x, int64_t h, int64_t w, int64_t c, const PilTaps& t,
                    int64_t out_w, uint8_t* y) {
#pragma omp parallel for schedule(static) if (h * out_w * c > 16384)
    for (int64_t r = 0; r < h; ++r)
        for (int64_t o = 0; o < out_w; ++o) {
            const int32_t* k = t.k.data() + o * t.n;
            const uint8_t* s = x + (r * w + t.lo[size_t(o)]) * c;
            for (int64_t ch = 0; ch < c; ++ch) {
                int64_t acc = int64_t(1) << (kPilBits - 1);
                for (int64_t j = 0; j < t.count[size_t(o)]; ++j) acc += int64_t(s[j * c + ch]) * k[j];
                y[(r * out_w + o) * c + ch] = pil_clip8(acc);
            }
        }
}

void pil_vertical(const uint8_t* x, int64_t row, const PilTaps& t, int64_t out_h, uint8_t* y) {
#pragma omp parallel for schedule(static) if (out_h * row > 16384)
    for (int64_t o = 0; o < out_h; ++o) {
        const int32_t* k = t.k.data() + o * t.n;
        const uint8_t* s = x + t.lo[size_t(o)] * row;
        for (int64_t i = 0; i < row; ++i) {
            int64_t acc = int64_t(1) << (kPilBits - 1);
            for (int64_t j = 0; j < t.count[size_t(o)]; ++j) acc += int64_t(s[j * row + i]) * k[j];
            y[o * row + i] = pil_clip8(acc);
        }
    }
}

// y[h, out_w, c] from x[h, w, c] along the width.
void pass_horizontal(const float* x, int64_t h, int64_t w, int64_t c, const Taps& t,
                     int64_t out_w, float* y) {
    std::vector<int64_t> off(t.idx.size());  // each tap's first float in the row
    for (size_t k = 0; k < off.size(); ++k) off[k] = t.idx[k] * c;
    const auto weighted_sums = detail::active_kernels().weighted_sums;
#pragma omp parallel for schedule(static) if (h * out_w * c > 16384)
    for (int64_t r = 0; r < h; ++r)
        weighted_sums(y + r * out_w * c, c, out_w, nullptr, x + r * w * c, off.data(),
                      t.w.data(), int(t.n), c, false);
}

// y[out_h, row] from x[h, row] along the height (row = w*c contiguous floats).
void pass_vertical(const float* x, int64_t row, const Taps& t, int64_t out_h, float* y) {
    std::vector<int64_t> off(t.idx.size());
    for (size_t k = 0; k < off.size(); ++k) off[k] = t.idx[k] * row;
    const auto weighted_sums = detail::active_kernels().weighted_sums;
#pragma omp parallel for schedule(static) if (out_h * row > 16384)
    for (int64_t o = 0; o < out_h; ++o)
        weighted_sums(y + o * row, row, 1, nullptr, x, off.data() + o * t.n,
                      t.w.data() + o * t.n, int(t.n), row, false);
}

// Horizontal then vertical (torch's order); a null taps pointer skips that axis.
void separable(const float* x, int64_t h, int64_t w, int64_t c, const Taps* tw, int64_t out_w,
               const Taps* th, int64_t out_h, float* y) {
    if (!tw && !th) {
        std::memcpy(y, x, size_t(h * w * c) * sizeof(float));
        return;
    }
    if (!th) {
        pass_horizontal(x, h, w, c, *tw, out_w, y);
        return;
    }
    if (!tw) {
        pass_vertical(x, w * c, *th, out_h, y);
        return;
    }
    std::vector<float> tmp(size_t(h * out_w * c));
    pass_horizontal(x, h, w, c, *tw, out_w, tmp.data());
    pass_vertical(tmp.data(), out_w * c, *th, out_h, y);
}

void check_sizes(const char* what, int64_t h, int64_t w, int64_t c, int64_t out_h,
                 int64_t out_w) {
    NEMO_CHECK(h > 0 && w > 0 && c > 0 && out_h > 0 && out_w > 0, what, ": bad sizes [", h,
               ", ", w, ", ", c, "] -> [", out_h, ", ", out_w, "]");
}

}  // namespace

void upsample_bilinear2x_align_corners(const float* x, int64_t h, int64_t w, int64_t c,
                                       float* y) {
    check_sizes("upsample_bilinear2x_align_corners", h, w, c, 2 * h, 2 * w);
    const Taps tw = taps_linear_align_corners(w, 2 * w), th = taps_linear_align_corners(h, 2 * h);
    separable(x, h, w, c, &tw, 2 * w, &th, 2 * h, y);
}

void resize_bicubic_scale(const float* x, int64_t h, int64_t w, int64_t c, double scale_h,
                          double scale_w, int64_t out_h, int64_t out_w, float* y) {
    check_sizes("resize_bicubic_scale", h, w, c, out_h, out_w);
    NEMO_CHECK(scale_h > 0 && scale_w > 0, "resize_bicubic_scale: scale factors ", scale_h, ", ",
               scale_w, " must be positive");
    const Taps tw = taps_cubic_scale(w, out_w, scale_w), th = taps_cubic_scale(h, out_h, scale_h);
    separable(x, h, w, c, &tw, out_w, &th, out_h, y);
}

void resize_bicubic_antialias(const float* x, int64_t h, int64_t w, int64_t c, int64_t out_h,
                              int64_t out_w, float* y) {
    check_sizes("resize_bicubic_antialias", h, w, c, out_h, out_w);
    // torch skips an axis whose size does not change.
    Taps tw, th;
    if (out_w != w) tw = taps_cubic_antialias(w, out_w);
    if (out_h != h) th = taps_cubic_antialias(h, out_h);
    separable(x, h, w, c, out_w != w ? &tw : nullptr, out_w, out_h != h ? &th : nullptr, out_h,
              y);
}

void resize_bicubic_pil(const uint8_t* x, int64_t h, int64_t w, int64_t c, int64_t out_h,
                        int64_t out_w, uint8_t* y) {
    check_sizes("resize_bicubic_pil", h, w, c, out_h, out_w);
    if (out_w == w && out_h == h) {
        std::memcpy(y, x, size_t(h * w * c));
        return;
    }
    if (out_h == h) return pil_horizontal(x, h, w, c, taps_pil_bicubic(w, out_w), out_w, y);
    const PilTaps th = taps_pil_bicubic(h, out_h);
    if (out_w == w) return pil_vertical(x, w * c, th, out_h, y);
    std::vector<uint8_t> tmp(size_t(h * out_w * c));
    pil_horizontal(x, h, w, c, taps_pil_bicubic(w, out_w), out_w, tmp.data());
    pil_vertical(tmp.data(), out_w * c, th, out_h, y);
}

void resize_nearest(const float* x, int64_t h, int64_t w, int64_t c, int64_t out_h,
                    int64_t out_w, float* y) {
    check_sizes("resize_nearest", h, w, c, out_h, out_w);
    // torch nearest_idx: float scale in / out, floor, clamped to the last index.
    auto src = [](int64_t o, int64_t in, int64_t out) -> int64_t {
        if (out == in) return o;
        if (out == 2 * in) return o >> 1;
        const float scale = float(in) / float(out);
        return std::min<int64_t>(int64_t(std::floor(float(o) * scale)), in - 1);
    };
    std::vector<int64_t> sx(static_cast<size_t>(out_w));
    for (int64_t o = 0; o < out_w; ++o) sx[size_t(o)] = src(o, w, out_w);
#pragma omp parallel for schedule(static) if (out_h * out_w * c > 16384)
    for (int64_t oy = 0; oy < out_h; ++oy) {
        const float* xr = x + src(oy, h, out_h) * w * c;
        for (int64_t ox = 0; ox < out_w; ++ox)
            std::memcpy(y + (oy * out_w + ox) * c, xr + sx[size_t(ox)] * c,
                        size_t(c) * sizeof(float));
    }
}

namespace {

// Bilinear x2 with align_corners=True along one axis: output o reads inputs i0, i1
// with weights 1 - f, f.
struct Lerp {
    int64_t i0, i1;
    float f;
};
std::vector<Lerp> lerp_up2(int64_t in) {
    const int64_t out = 2 * in;
    std::vector<Lerp> t(static_cast<size_t>(out));
    for (int64_t o = 0; o < out; ++o) {
        const double src = double(o) * double(in - 1) / double(out - 1);
        const int64_t i0 = std::min<int64_t>(int64_t(src), in - 1);
        t[size_t(o)] = {i0, std::min<int64_t>(i0 + 1, in - 1), float(src - double(i0))};
    }
    return t;
}

// Packs rows of 6 entries, of which the first `taps` are used, to rows of `taps` entries.
void compact(std::vector<int64_t>& off, std::vector<float>& w, int64_t rows, int taps) {
    for (int64_t r = 0; r < rows; ++r)
        for (int k = 0; k < taps; ++k) {
            off[size_t(r * taps + k)] = off[size_t(r * 6 + k)];
            w[size_t(r * taps + k)] = w[size_t(r * 6 + k)];
        }
}

}  // namespace

void upsample2x_tap_sum3x3(const float* t, int64_t h, int64_t w, int64_t c,
                           const float* tap_bias, const float* bias, Epilogue ep, float* y) {
    NEMO_CHECK(h > 0 && w > 0 && c > 0, "upsample2x_tap_sum3x3: empty map [", h, ", ", w, ", ",
               c, "]");
    NEMO_CHECK(ep == Epilogue::none || ep == Epilogue::relu,
               "upsample2x_tap_sum3x3: only none or relu epilogues");
    const int64_t ho = 2 * h, wo = 2 * w, row = 9 * c;
    const std::vector<Lerp> ly = lerp_up2(h), lx = lerp_up2(w);
    // The x-interpolation of a constant is the constant, so each tap bias counts only for
    // the taps inside the map: per kernel row (ky, all kx) it is added where that row of
    // the upsampled map exists, which leaves three cases (the first, inner, last rows).
    std::vector<float> row_bias[3];  // [3 * c]: sum of the tap biases of the rows inside
    for (int e = 0; e < 3; ++e) {
        row_bias[e].assign(size_t(3 * c), 0.0f);
        if (tap_bias)
            for (int ky = 0; ky < 3; ++ky)
                if (!(e == 0 && ky == 0) && !(e == 2 && ky == 2))
                    for (int64_t i = 0; i < 3 * c; ++i)
                        row_bias[e][size_t(i)] += tap_bias[ky * 3 * c + i];
    }
    const std::vector<float> zeros(size_t(c), 0.0f);
    if (!bias) bias = zeros.data();
    // The x-interpolation, the same for every output row: output column ox reads, per
    // kernel column kx inside the map, s[i0, kx] and s[i1, kx] with weights 1 - f, f; the
    // first and last columns have 4 such taps (one kernel column outside), the others 6.
    // Row ox of the table starts at 6 ox, its taps first.
    std::vector<int64_t> xoff(size_t(wo * 6), 0);
    std::vector<float> xw(size_t(wo * 6), 0.0f);
    for (int64_t ox = 0; ox < wo; ++ox) {
        size_t k = size_t(ox * 6);
        for (int kx = 0; kx < 3; ++kx) {
            const int64_t ux = ox + kx - 1;
            if (ux < 0 || ux >= wo) continue;
            const Lerp& l = lx[size_t(ux)];
            xoff[k] = (l.i0 * 3 + kx) * c;
            xoff[k + 1] = (l.i1 * 3 + kx) * c;
            xw[k] = 1.0f - l.f;
            xw[k + 1] = l.f;
            k += 2;
        }
    }
    const auto weighted_sums = detail::active_kernels().weighted_sums;
    auto x_pass = [&](const float* s, float* yrow) {  // the first, inner and last columns
        const bool relu = ep == Epilogue::relu;
        weighted_sums(yrow, c, 1, bias, s, xoff.data(), xw.data(), 4, c, relu);
        if (wo > 2)
            weighted_sums(yrow + c, c, wo - 2, bias, s, xoff.data() + 6, xw.data() + 6, 6, c, relu);
        weighted_sums(yrow + (wo - 1) * c, c, 1, bias, s, xoff.data() + (wo - 1) * 6,
                      xw.data() + (wo - 1) * 6, 4, c, relu);
    };
#pragma omp parallel
    {
        // s[j, kx, :] = the tap biases of the rows inside plus, over those kernel rows ky,
        // the y-interpolated low-res values of tap (ky, kx) (weights 1 - f, f).
        std::vector<float> sbuf(size_t(w * 3 * c)), yw(size_t(w * 6));
        std::vector<int64_t> yoff(size_t(w * 6));
#pragma omp for schedule(static)
        for (int64_t oy = 0; oy < ho; ++oy) {
            int taps = 0;
            for (int ky = 0; ky < 3; ++ky) {
                const int64_t uy = oy + ky - 1;  // row of the upsampled map
                if (uy < 0 || uy >= ho) continue;
                const Lerp& a = ly[size_t(uy)];
                for (int64_t j = 0; j < w; ++j) {
                    yoff[size_t(j * 6 + taps)] = (a.i0 * w + j) * row + ky * 3 * c;
                    yoff[size_t(j * 6 + taps + 1)] = (a.i1 * w + j) * row + ky * 3 * c;
                    yw[size_t(j * 6 + taps)] = 1.0f - a.f;
                    yw[size_t(j * 6 + taps + 1)] = a.f;
                }
                taps += 2;
            }
            // Rows of 6 entries, the first `taps` of them used: tap r's entries start at 6 r.
            compact(yoff, yw, w, taps);
            weighted_sums(sbuf.data(), 3 * c, w, row_bias[oy == 0 ? 0 : oy == ho - 1 ? 2 : 1].data(),
                          t, yoff.data(), yw.data(), taps, 3 * c, false);
            x_pass(sbuf.data(), y + oy * wo * c);
        }
    }
}

}  // namespace nemo::kernels
