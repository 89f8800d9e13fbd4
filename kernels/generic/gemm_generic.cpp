// The generic ISA: portable C++ kernels, which every build has (kernels/microkernels.hpp).
// The loops vectorise with whatever SIMD the baseline target has.
#include <algorithm>
#include <cmath>

#include "core/bf16.hpp"
#include "kernels/microkernels.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kGenericMr = 4;

// The vector operations of the kernels written once in simd_kernels.hpp, on one float:
// the generic table takes its Winograd transforms from there.
struct Scalar {
    using reg = float;
    static constexpr int W = 1;
    static reg zero() { return 0.0f; }
    static reg set1(float x) { return x; }
    static reg load(const float* p) { return *p; }
    static reg load_n(const float* p, int) { return *p; }
    static void store(float* p, reg v) { *p = v; }
    static void store_n(float* p, reg v, int) { *p = v; }
    static reg add(reg a, reg b) { return a + b; }
    static reg sub(reg a, reg b) { return a - b; }
    static reg fmadd(reg a, reg b, reg c) { return a * b + c; }
    static reg max(reg a, reg b) { return a > b ? a : b; }
};

template <size_t N>
float horner(const float (&c)[N], float x) {
    float p = c[N - 1];
    for (size_t i = N - 1; i-- > 0;) p = p * x + c[i];
    return p;
}

float exp2_poly(float y) {
    y = std::min(std::max(y, kExp2Min), kExp2Max);
    const float n = std::nearbyint(y);
    return std::ldexp(horner(kExp2, y - n), int(n));
}

float erf_poly(float x) {
    const float ax = std::fabs(x);
    if (ax < 1.0f) return x * horner(kErfP, x * x);
    const float a = std::min(ax, 4.0f);  // erf(4) rounds to 1 in float
    const float x2 = a * a;
    const float x2_err = std::fma(a, a, -x2);  // a^2 = x2 + x2_err exactly
    const float e = exp2_poly(-x2 * kLog2e) * (1.0f - x2_err);
    return std::copysign(1.0f - e * horner(kErfcQ, 1.0f / (1.0f + 0.5f * a)), x);
}

float activate(Epilogue act, float v) {
    switch (act) {
        case Epilogue::none: return v;
        case Epilogue::relu: return v > 0.0f ? v : 0.0f;
        case Epilogue::gelu: return 0.5f * v * (1.0f + erf_poly(v * 0.70710678118654752f));
        case Epilogue::leaky_relu: return v > 0.0f ? v : 0.01f * v;
    }
    return v;
}

// The epilogue of TileArgs on one value v (= AB) of row r, column j.
float finish(const TileArgs& t, int r, int j, float v) {
    float* c = t.c + r * t.ldc + j;
    if (t.accumulate) v += *c * (t.row_scale ? t.row_scale[r] : 1.0f);
    if (t.bias) v += t.bias[j];
    v = activate(t.act, v);
    if (t.residual) v += t.residual[r * t.ldr + j];
    return v;
}

// Plain loops over a kGenericMr x kPanel accumulator; the column loop vectorises with
// whatever SIMD the baseline target has.
void generic_tile(const TileArgs& t) {
    float acc[kGenericMr][kPanel] = {};
    float wide[kPanel];  // one k row of a bf16 panel, widened
    for (int64_t p = 0; p < t.kc; ++p) {
        const float* a = t.a + p * t.a_stride;
        const float* b = t.b + p * t.b_stride;
        if (t.b16) {
            const uint16_t* h = t.b16 + (p / 2) * 2 * kPanel + p % 2;
            for (int j = 0; j < t.n; ++j) wide[j] = bf16_to_f32(h[2 * j]);
            b = wide;
        }
        for (int r = 0; r < t.m; ++r) {
            const float ar = a[r * t.a_rstride];
#pragma omp simd
            for (int j = 0; j < t.n; ++j) acc[r][j] += ar * b[j];
        }
    }
    for (int r = 0; r < t.m; ++r)
        for (int j = 0; j < t.n; ++j) t.c[r * t.ldc + j] = finish(t, r, j, acc[r][j]);
}

}  // namespace

// int32 sums over k groups of 4 (an int8 panel row), A in any I8Rows form; the u8 form's
// offset is taken off A's values as they are read, so no column-sum correction is needed.
void generic_tile_i8(const TileArgs& t) {
    int32_t acc[kGenericMr][kPanel] = {};
    const int64_t kp = i8_panel_k(t.kc);
    const int bytes = i8_rows_bytes(t.i8_form);
    const auto* a8 = static_cast<const uint8_t*>(t.a8);
    for (int r = 0; r < t.m; ++r) {
        const uint8_t* row = a8 + r * t.a8_rstride * bytes;
        for (int64_t p = 0; p < kp; ++p) {
            int32_t a;
            if (t.i8_form == I8Rows::s16) a = reinterpret_cast<const int16_t*>(row)[p];
            else if (t.i8_form == I8Rows::u8) a = int32_t(row[p]) - 128;
            else a = int8_t(row[p]);
            const int8_t* b = t.b8 + (p / 4) * 4 * kPanel + p % 4;
#pragma omp simd
            for (int j = 0; j < kPanel; ++j) acc[r][j] += a * int32_t(b[4 * j]);
        }
    }
    for (int r = 0; r < t.m; ++r)
        for (int j = 0; j < t.n; ++j)
            t.c[r * t.ldc + j] = finish(t, r, j, float(acc[r][j]) * t.a_scale[r] * t.b_scale[j]);
}

float generic_quantize_i8(const float* x, int64_t n, int64_t n_pad, void* dst, I8Rows form) {
    float amax = 0.0f;
    for (int64_t i = 0; i < n; ++i) amax = std::max(amax, std::fabs(x[i]));
    const float inv = amax > 0.0f ? 127.0f / amax : 0.0f;
    for (int64_t i = 0; i < n_pad; ++i) {
        const int q = i < n ? int(std::clamp(std::nearbyint(x[i] * inv), -127.0f, 127.0f)) : 0;
        if (form == I8Rows::s16) static_cast<int16_t*>(dst)[i] = int16_t(q);
        else if (form == I8Rows::u8) static_cast<uint8_t*>(dst)[i] = uint8_t(q + 128);
        else static_cast<int8_t*>(dst)[i] = int8_t(q);
    }
    return amax / 127.0f;
}

namespace {

void generic_erf(const float* x, float* y, int64_t n) {
#pragma omp simd
    for (int64_t i = 0; i < n; ++i) y[i] = erf_poly(x[i]);
}

void generic_softmax_cols(float* s, int64_t ld, int rows, int cols, float* m, float* l,
                          float* corr) {
    for (int c = 0; c < cols; ++c) {
        float mx = m[c];
        for (int r = 0; r < rows; ++r) mx = std::max(mx, s[r * ld + c]);
        float sum = 0.0f;
        for (int r = 0; r < rows; ++r) {
            const float e = exp2_poly(s[r * ld + c] - mx);
            s[r * ld + c] = e;
            sum += e;
        }
        corr[c] = exp2_poly(m[c] - mx);
        l[c] = l[c] * corr[c] + sum;
        m[c] = mx;
    }
}

void generic_softmax_rows(float* s, int64_t ld, int rows, int cols, float* m, float* l,
                          float* corr) {
    for (int r = 0; r < rows; ++r) {
        float* row = s + r * ld;
        float mx = m[r];
        for (int c = 0; c < cols; ++c) mx = std::max(mx, row[c]);
        float sum = 0.0f;
        for (int c = 0; c < cols; ++c) sum += row[c] = exp2_poly(row[c] - mx);
        corr[r] = exp2_poly(m[r] - mx);
        l[r] = l[r] * corr[r] + sum;
        m[r] = mx;
    }
}

// A tap at a time over the n floats, so the loops vectorise at the baseline width.
void generic_weighted_sums(float* out, int64_t ldo, int64_t count, const float* base,
                           const float* src, const int64_t* off, const float* w, int taps,
                           int64_t n, bool relu) {
    for (int64_t r = 0; r < count; ++r, out += ldo, off += taps, w += taps) {
        int k = 0;
        if (base) {
            std::copy(base, base + n, out);
        } else {
            const float* s = src + off[0];
            const float w0 = w[0];
#pragma omp simd
            for (int64_t i = 0; i < n; ++i) out[i] = s[i] * w0;
            k = 1;
        }
        for (; k < taps; ++k) {
            const float* s = src + off[k];
            const float wk = w[k];
#pragma omp simd
            for (int64_t i = 0; i < n; ++i) out[i] += s[i] * wk;
        }
        if (relu)
            for (int64_t i = 0; i < n; ++i) out[i] = std::max(out[i], 0.0f);
    }
}

}  // namespace

const IsaKernels& generic_kernels() {
    static const IsaKernels k{
        .isa = Isa::generic,
        .mr = kGenericMr,
        .tile = generic_tile,
        .erf = generic_erf,
        .softmax_cols = generic_softmax_cols,
        .softmax_rows = generic_softmax_rows,
        .winograd_in = winograd_in<Scalar>,
        .winograd_out = winograd_out<Scalar>,
        .weighted_sums = generic_weighted_sums,
        .mr_i8 = kGenericMr,
        .i8_rows = I8Rows::s8,
        .tile_i8 = generic_tile_i8,
        .quantize_i8 = generic_quantize_i8,
    };
    return k;
}

}  // namespace nemo::kernels::detail
