#pragma once
// The SIMD kernels written once over a vector-ops struct V (Avx512, Avx2, Neon), the
// int8 tile also over an int8 ops struct I (MaddAvx2, MaddAvx512, Vnni256, Vnni512,
// DotNeon), instantiated by the ISA files of kernels/x86/ and kernels/arm/ (gemm_*.cpp),
// each compiled with its own flags and including its intrinsics header first.
// Everything here has internal linkage: the instantiations must never be merged by the
// linker, or AVX-512 code could run on an AVX2-only CPU.
#include <algorithm>
#include <array>
#include <utility>

#include "kernels/microkernels.hpp"

namespace nemo::kernels::detail {
namespace {

template <class V, size_t N>
inline typename V::reg horner(const float (&c)[N], typename V::reg x) {
    typename V::reg p = V::set1(c[N - 1]);
    for (size_t i = N - 1; i-- > 0;) p = V::fmadd(p, x, V::set1(c[i]));
    return p;
}

template <class V>
inline typename V::reg exp2v(typename V::reg y) {
    y = V::min(V::max(y, V::set1(kExp2Min)), V::set1(kExp2Max));
    const typename V::reg n = V::round(y);
    return V::scale_pow2(horner<V>(kExp2, V::sub(y, n)), n);
}

// Same algorithm as the generic erf_poly (kernels/generic/gemm_generic.cpp).
template <class V>
inline typename V::reg erfv(typename V::reg x) {
    using R = typename V::reg;
    const R one = V::set1(1.0f);
    const R ax = V::abs(x);
    const R small = V::mul(x, horner<V>(kErfP, V::mul(x, x)));
    const R a = V::min(V::set1(4.0f), ax);  // keeps NaN; erf(4) rounds to 1
    const R x2 = V::mul(a, a);
    const R x2_err = V::fmsub(a, a, x2);
    const R e = V::mul(exp2v<V>(V::mul(x2, V::set1(-kLog2e))), V::sub(one, x2_err));
    const R u = V::div(one, V::fmadd(a, V::set1(0.5f), one));
    const R large = V::copysign(V::fnmadd(e, horner<V>(kErfcQ, u), one), x);
    return V::select_lt(ax, one, small, large);
}

template <class V>
inline typename V::reg activate(Epilogue act, typename V::reg v) {
    switch (act) {
        case Epilogue::none: return v;
        case Epilogue::relu: return V::max(v, V::zero());
        case Epilogue::gelu: {
            const auto half_v = V::mul(v, V::set1(0.5f));
            return V::fmadd(half_v, erfv<V>(V::mul(v, V::set1(0.70710678118654752f))), half_v);
        }
        case Epilogue::leaky_relu:
            return V::select_lt(v, V::zero(), V::mul(v, V::set1(0.01f)), v);
    }
    return v;
}

// The k loop of an M x NV-vector tile. Packed A (a_rstride == 1) is broadcast from one
// stream; ARows reads M rows of a row-major A in place. MaskB loads only the first n
// columns of B (a matrix read in place may end there).
template <class V, int M, int NV, bool ARows, bool MaskB>
inline void tile_loop(const TileArgs& t, typename V::reg (&acc)[M][NV]) {
    using R = typename V::reg;
    int nb[NV];
    for (int v = 0; v < NV; ++v) nb[v] = std::clamp(t.n - v * V::W, 0, V::W);
    const float* a = t.a;
    const float* b = t.b;
    const int64_t rs = ARows ? t.a_rstride : 1;
    for (int64_t p = 0; p < t.kc; ++p) {
        R bv[NV];
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v)
            bv[v] = MaskB ? V::load_n(b + v * V::W, nb[v]) : V::load(b + v * V::W);
#pragma GCC unroll 16
        for (int r = 0; r < M; ++r) {
            const R ar = V::set1(a[r * rs]);
#pragma GCC unroll 4
            for (int v = 0; v < NV; ++v) acc[r][v] = V::fmadd(ar, bv[v], acc[r][v]);
        }
        a += t.a_stride;
        b += t.b_stride;
    }
}

// The k loop over a bf16 B panel (t.b16), widened exactly: per k pair, one load of W
// lanes gives W columns of both k (V::bf16_even / bf16_odd split them). Each accumulator
// sees p, then p + 1, as in tile_loop, so the results equal f32 panels' bit for bit. The
// odd half is widened after the even half's FMAs, from L1, so no more than NV widened
// vectors are live beside the accumulators.
template <class V, int M, int NV, bool ARows>
inline void tile_loop_b16(const TileArgs& t, typename V::reg (&acc)[M][NV]) {
    using R = typename V::reg;
    const float* a = t.a;
    const uint16_t* b = t.b16;
    const int64_t rs = ARows ? t.a_rstride : 1;
    auto step = [&](const float* ap, auto widen) {
        R bv[NV];
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v) bv[v] = widen(b + v * 2 * V::W);
#pragma GCC unroll 16
        for (int r = 0; r < M; ++r) {
            const R ar = V::set1(ap[r * rs]);
#pragma GCC unroll 4
            for (int v = 0; v < NV; ++v) acc[r][v] = V::fmadd(ar, bv[v], acc[r][v]);
        }
    };
    const auto even = [](const uint16_t* p) { return V::bf16_even(p); };
    const auto odd = [](const uint16_t* p) { return V::bf16_odd(p); };
    for (int64_t p = 0; p + 1 < t.kc; p += 2) {
        step(a, even);
        step(a + t.a_stride, odd);
        a += 2 * t.a_stride;
        b += 2 * kPanel;
    }
    if (t.kc % 2) step(a, even);
}

// The epilogue of TileArgs on x = AB for row r, columns col .. col + n - 1 (n <= V::W):
// accumulation, bias, activation and residual, then the store.
template <class V>
inline void finish_store(const TileArgs& t, int r, int col, typename V::reg x, int n) {
    float* c = t.c + r * t.ldc + col;
    if (t.accumulate) {
        const typename V::reg old = V::load_n(c, n);
        x = t.row_scale ? V::fmadd(old, V::set1(t.row_scale[r]), x) : V::add(old, x);
    }
    if (t.bias) x = V::add(x, V::load_n(t.bias + col, n));
    x = activate<V>(t.act, x);
    if (t.residual) x = V::add(x, V::load_n(t.residual + r * t.ldr + col, n));
    V::store_n(c, x, n);
}

// Stores an M x NV-vector tile: columns past t.n are not stored.
template <class V, int M, int NV>
inline void store_tile(const TileArgs& t, typename V::reg (&acc)[M][NV]) {
    int nv_cols[NV];
    for (int v = 0; v < NV; ++v) nv_cols[v] = std::clamp(t.n - v * V::W, 0, V::W);
#pragma GCC unroll 16
    for (int r = 0; r < M; ++r) {
        // Unrolled so acc[r][v] has constant indices: otherwise (NEON's NV = 4) GCC keeps
        // acc in memory and stores it in every k step.
#pragma GCC unroll 8
        for (int v = 0; v < NV; ++v)
            if (nv_cols[v]) finish_store<V>(t, r, v * V::W, acc[r][v], nv_cols[v]);
    }
}

// M rows x NV vectors of the register tile; columns past t.n are neither read from an
// f32 B nor stored (a bf16 B is always a zero-padded panel).
template <class V, int M, int NV>
void tile_m(const TileArgs& t) {
    using R = typename V::reg;
    R acc[M][NV];
#pragma GCC unroll 16
    for (int r = 0; r < M; ++r)
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v) acc[r][v] = V::zero();
    const bool arows = t.a_rstride != 1, mask_b = t.n < NV * V::W;
    if (t.b16) {
        if (arows) tile_loop_b16<V, M, NV, true>(t, acc);
        else tile_loop_b16<V, M, NV, false>(t, acc);
    } else if (arows) {
        if (mask_b) tile_loop<V, M, NV, true, true>(t, acc);
        else tile_loop<V, M, NV, true, false>(t, acc);
    } else {
        if (mask_b) tile_loop<V, M, NV, false, true>(t, acc);
        else tile_loop<V, M, NV, false, false>(t, acc);
    }
    store_tile<V, M, NV>(t, acc);
}

// t restricted to the columns j0 .. j0 + width of its panel (and of C, bias, residual).
inline TileArgs column_slice(const TileArgs& t, int j0, int width) {
    TileArgs s = t;
    if (s.b8) {
        s.b8 += 4 * j0;  // four k per column in an int8 panel row
        s.b_scale += j0;
        if (s.b_colsum) s.b_colsum += j0;
    } else if (s.b16) {
        s.b16 += 2 * j0;  // two k per column in a bf16 panel row
    } else {
        s.b += j0;
    }
    s.c += j0;
    if (s.bias) s.bias += j0;
    if (s.residual) s.residual += j0;
    s.n = std::min(width, t.n - j0);
    return s;
}

// T::run<m> for m = 1..sizeof...(I), so a tail row block runs no padding rows.
template <class T, size_t... I>
constexpr auto row_tiles(std::index_sequence<I...>) {
    return std::array<void (*)(const TileArgs&), sizeof...(I)>{&T::template run<int(I) + 1>...};
}

// A tile of up to MR rows and Width columns (T::run<m>) over one panel: a narrower tile
// walks the panel in column slices.
template <class T, int MR, int Width>
void panel_tile(const TileArgs& t) {
    static constexpr auto tiles = row_tiles<T>(std::make_index_sequence<MR>());
    if constexpr (Width == kPanel) {
        tiles[t.m - 1](t);
    } else {
        for (int j0 = 0; j0 < t.n; j0 += Width) tiles[t.m - 1](column_slice(t, j0, Width));
    }
}

template <class V, int NV>
struct F32Tile {
    template <int M>
    static void run(const TileArgs& t) { tile_m<V, M, NV>(t); }
};

template <class V, int MR, int NV>
void tile(const TileArgs& t) {
    panel_tile<F32Tile<V, NV>, MR, NV * V::W>(t);
}

// The int8 tile (tile_i8) of M rows x NV accumulators over an int8 ops struct I, whose
// accumulator holds int32 sums of I::C columns: per k group (4 k, an int8 panel row),
// I::load_b reads 4 * I::C bytes of B, I::bcast_a broadcasts the group of one A row
// (elements of I::bytes in the ISA's I8Rows form) and I::dot adds their products. At the
// store, I::sums turns I::P accumulators into n <= V::W floats from column col (the exact
// int32 sums, corrected for the u8 form's offset with b_colsum), which are scaled as generic_tile_i8 scales them (a_scale[r],
// then b_scale[j]) and finished as the f32 tiles are.
template <class V, class I, int M, int NV>
void tile_i8_m(const TileArgs& t) {
    using A = typename I::acc;
    using R = typename V::reg;
    static_assert(NV * I::C % V::W == 0 && I::P * I::C == V::W);
    A acc[M][NV];
#pragma GCC unroll 16
    for (int r = 0; r < M; ++r)
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v) acc[r][v] = I::zero();
    const auto* a = static_cast<const uint8_t*>(t.a8);
    const int64_t rs = t.a8_rstride * I::bytes;
    const int8_t* b = t.b8;
    const int64_t groups = i8_panel_k(t.kc) / 4;
    for (int64_t g = 0; g < groups; ++g) {
        A bv[NV];
#pragma GCC unroll 4
        for (int v = 0; v < NV; ++v) bv[v] = I::load_b(b + v * 4 * I::C);
#pragma GCC unroll 16
        for (int r = 0; r < M; ++r) {
            const A ar = I::bcast_a(a + r * rs + g * 4 * I::bytes);
#pragma GCC unroll 4
            for (int v = 0; v < NV; ++v) acc[r][v] = I::dot(acc[r][v], ar, bv[v]);
        }
        b += 4 * kPanel;
    }
    constexpr int F = NV / I::P;  // float vectors per row
#pragma GCC unroll 16
    for (int r = 0; r < M; ++r) {
        const R sa = V::set1(t.a_scale[r]);
#pragma GCC unroll 4
        for (int f = 0; f < F; ++f) {
            const int col = f * V::W, n = std::clamp(t.n - col, 0, V::W);
            if (!n) continue;
            const R x = I::sums(&acc[r][f * I::P], t.b_colsum, col, n);
            finish_store<V>(t, r, col, V::mul(V::mul(x, sa), V::load_n(t.b_scale + col, n)), n);
        }
    }
}

template <class V, class I, int NV>
struct I8Tile {
    template <int M>
    static void run(const TileArgs& t) { tile_i8_m<V, I, M, NV>(t); }
};

template <class V, class I, int MR, int NV>
void tile_i8(const TileArgs& t) {
    panel_tile<I8Tile<V, I, NV>, MR, NV * I::C>(t);
}

// quantize_i8 (kernels/microkernels.hpp) V::W floats at a time: the same products x * inv,
// rounded to nearest even and clamped, as generic_quantize_i8, so the same q bit for bit.
// Past n the loads read zeros, so the padding up to n_pad is q = 0 as well.
template <class V>
float quantize_i8(const float* x, int64_t n, int64_t n_pad, void* dst, I8Rows form) {
    using R = typename V::reg;
    constexpr int W = V::W;
    R m0 = V::zero(), m1 = V::zero();  // two chains hide max's latency
    int64_t i = 0;
    for (; i + 2 * W <= n; i += 2 * W) {
        m0 = V::max(m0, V::abs(V::load(x + i)));
        m1 = V::max(m1, V::abs(V::load(x + i + W)));
    }
    for (; i < n; i += W) m0 = V::max(m0, V::abs(V::load_n(x + i, int(std::min<int64_t>(W, n - i)))));
    float lanes[W];
    V::store(lanes, V::max(m0, m1));
    float amax = 0.0f;
    for (float l : lanes) amax = std::max(amax, l);
    const float inv = amax > 0.0f ? 127.0f / amax : 0.0f;
    const R vinv = V::set1(inv), lo = V::set1(-127.0f), hi = V::set1(127.0f);
    const R offset = V::set1(form == I8Rows::u8 ? 128.0f : 0.0f);
    for (i = 0; i < n_pad; i += W) {
        const int w = int(std::min<int64_t>(W, n_pad - i));
        const int valid = int(std::clamp<int64_t>(n - i, 0, W));
        const R v = valid == W ? V::load(x + i) : V::load_n(x + i, valid);
        const R q = V::add(V::min(V::max(V::round(V::mul(v, vinv)), lo), hi), offset);
        if (form == I8Rows::s16) V::store_i16(static_cast<int16_t*>(dst) + i, q, w);
        else V::store_i8(static_cast<uint8_t*>(dst) + i, q, w);
    }
    return amax / 127.0f;
}

// out[r] = sum_k mat[r * cols + k] in[k] with the coefficients known at compile time:
// zeros skipped, +-1 an add or subtract, the sum started from -0 (x + -0 == x exactly).
template <class V, const auto& Mat, int Cols, int R, int... K>
inline typename V::reg mat_row(const typename V::reg* in, std::integer_sequence<int, K...>) {
    typename V::reg acc = V::set1(-0.0f);
    ((acc = Mat[R * Cols + K] == 0.0f    ? acc
            : Mat[R * Cols + K] == 1.0f  ? V::add(acc, in[K])
            : Mat[R * Cols + K] == -1.0f ? V::sub(acc, in[K])
                                         : V::fmadd(V::set1(Mat[R * Cols + K]), in[K], acc)),
     ...);
    return acc;
}

template <class V, const auto& Mat, int Cols, int... R>
inline void mat_apply(const typename V::reg* in, typename V::reg* out,
                      std::integer_sequence<int, R...>) {
    ((out[R] = mat_row<V, Mat, Cols, R>(in, std::make_integer_sequence<int, Cols>{})), ...);
}

// One channel vector (n <= V::W lanes from channel c0) of Winograd's input transform:
// V = B^T d B, a column and then a row of the tile at a time, in registers.
template <class V, int M>
inline void winograd_in_vector(const float* const* d, bool relu, int64_t c0, int n, float* v,
                               int64_t ldv) {
    using R = typename V::reg;
    using W = WinogradMatrices<M>;
    constexpr int a = W::a;
    const auto rows = std::make_integer_sequence<int, a>{};
    R t[a][a];  // t = B^T d, stored transposed: t[col][row]
    for (int j = 0; j < a; ++j) {
        R col[a];
        for (int i = 0; i < a; ++i) {
            const float* p = d[i * a + j];
            col[i] = !p ? V::zero() : n == V::W ? V::load(p + c0) : V::load_n(p + c0, n);
            if (relu) col[i] = V::max(col[i], V::zero());
        }
        mat_apply<V, W::bt, a>(col, t[j], rows);
    }
    for (int i = 0; i < a; ++i) {
        R row[a], out[a];
        for (int j = 0; j < a; ++j) row[j] = t[j][i];
        mat_apply<V, W::bt, a>(row, out, rows);
        for (int j = 0; j < a; ++j) {
            float* dst = v + (i * a + j) * ldv + c0;
            if (n == V::W) V::store(dst, out[j]);
            else V::store_n(dst, out[j], n);
        }
    }
}

template <class V, int M>
void winograd_in_m(const float* const* d, bool relu, int64_t c, float* v, int64_t ldv) {
    int64_t c0 = 0;
    for (; c0 + V::W <= c; c0 += V::W) winograd_in_vector<V, M>(d, relu, c0, V::W, v, ldv);
    if (c0 < c) winograd_in_vector<V, M>(d, relu, c0, int(c - c0), v, ldv);
}

template <class V>
void winograd_in(int m, const float* const* d, bool relu_input, int64_t c, float* v,
                 int64_t ldv) {
    if (m == 2) winograd_in_m<V, 2>(d, relu_input, c, v, ldv);
    else winograd_in_m<V, 4>(d, relu_input, c, v, ldv);
}

// One channel vector of the output transform: Y = A^T M A, then bias, ReLU, residual.
template <class V, int M>
inline void winograd_out_vector(const float* mo, int64_t ldm, int64_t c0, int n,
                                const float* bias, bool relu, float* const* y,
                                const float* const* residual) {
    using R = typename V::reg;
    using W = WinogradMatrices<M>;
    constexpr int a = W::a;
    R t[a][M];  // t = A^T M, stored transposed: t[col][row]
    for (int j = 0; j < a; ++j) {
        R col[a];
        for (int i = 0; i < a; ++i) {
            const float* p = mo + (i * a + j) * ldm + c0;
            col[i] = n == V::W ? V::load(p) : V::load_n(p, n);
        }
        mat_apply<V, W::at, a>(col, t[j], std::make_integer_sequence<int, M>{});
    }
    const R b = n == V::W ? V::load(bias + c0) : V::load_n(bias + c0, n);
    for (int i = 0; i < M; ++i) {
        R row[a], out[M];
        for (int j = 0; j < a; ++j) row[j] = t[j][i];
        mat_apply<V, W::at, a>(row, out, std::make_integer_sequence<int, M>{});
        for (int j = 0; j < M; ++j) {
            float* dst = y[i * M + j];
            if (!dst) continue;
            R val = V::add(out[j], b);
            if (relu) val = V::max(val, V::zero());
            if (residual) {
                const float* r = residual[i * M + j] + c0;
                val = V::add(val, n == V::W ? V::load(r) : V::load_n(r, n));
            }
            if (n == V::W) V::store(dst + c0, val);
            else V::store_n(dst + c0, val, n);
        }
    }
}

template <class V, int M>
void winograd_out_m(const float* mo, int64_t ldm, int64_t c, const float* bias, bool relu,
                    float* const* y, const float* const* residual) {
    int64_t c0 = 0;
    for (; c0 + V::W <= c; c0 += V::W)
        winograd_out_vector<V, M>(mo, ldm, c0, V::W, bias, relu, y, residual);
    if (c0 < c) winograd_out_vector<V, M>(mo, ldm, c0, int(c - c0), bias, relu, y, residual);
}

template <class V>
void winograd_out(int m, const float* mo, int64_t ldm, int64_t c, const float* bias,
                  Epilogue ep, float* const* y, const float* const* residual) {
    const bool relu = ep == Epilogue::relu;
    if (m == 2) winograd_out_m<V, 2>(mo, ldm, c, bias, relu, y, residual);
    else winograd_out_m<V, 4>(mo, ldm, c, bias, relu, y, residual);
}

template <class V>
inline typename V::reg weighted_sum_vector(const float* base, const float* src,
                                           const int64_t* off, const float* w, int taps,
                                           int64_t i, int n, bool relu) {
    auto ld = [&](const float* p) { return n == V::W ? V::load(p + i) : V::load_n(p + i, n); };
    typename V::reg acc = base ? ld(base) : V::mul(ld(src + off[0]), V::set1(w[0]));
    for (int k = base ? 0 : 1; k < taps; ++k)
        acc = V::add(acc, V::mul(ld(src + off[k]), V::set1(w[k])));
    return relu ? V::max(acc, V::zero()) : acc;
}

template <class V>
void weighted_sums(float* out, int64_t ldo, int64_t count, const float* base, const float* src,
                   const int64_t* off, const float* w, int taps, int64_t n, bool relu) {
    for (int64_t r = 0; r < count; ++r, out += ldo, off += taps, w += taps) {
        int64_t i = 0;
        for (; i + V::W <= n; i += V::W)
            V::store(out + i, weighted_sum_vector<V>(base, src, off, w, taps, i, V::W, relu));
        if (i < n) {
            const int rest = int(n - i);
            V::store_n(out + i, weighted_sum_vector<V>(base, src, off, w, taps, i, rest, relu),
                       rest);
        }
    }
}

template <class V>
void erf_n(const float* x, float* y, int64_t n) {
    int64_t i = 0;
    for (; i + V::W <= n; i += V::W) V::store(y + i, erfv<V>(V::load(x + i)));
    if (i < n) {
        const int rest = int(n - i);
        V::store_n(y + i, erfv<V>(V::load_n(x + i, rest)), rest);
    }
}

template <class V>
void softmax_cols(float* s, int64_t ld, int rows, int cols, float* m, float* l, float* corr) {
    using R = typename V::reg;
    for (int c0 = 0; c0 < cols; c0 += V::W) {
        const int n = std::min(V::W, cols - c0);
        const R m_old = V::load_n(m + c0, n);
        R mx = m_old;
        for (int r = 0; r < rows; ++r) mx = V::max(mx, V::load_n(s + r * ld + c0, n));
        R sum = V::zero();
        for (int r = 0; r < rows; ++r) {
            float* row = s + r * ld + c0;
            const R e = exp2v<V>(V::sub(V::load_n(row, n), mx));
            V::store_n(row, e, n);
            sum = V::add(sum, e);
        }
        const R cr = exp2v<V>(V::sub(m_old, mx));
        V::store_n(corr + c0, cr, n);
        V::store_n(l + c0, V::fmadd(V::load_n(l + c0, n), cr, sum), n);
        V::store_n(m + c0, mx, n);
    }
}

template <class V>
void softmax_rows(float* s, int64_t ld, int rows, int cols, float* m, float* l, float* corr) {
    using R = typename V::reg;
    const int full = cols / V::W * V::W;
    for (int r = 0; r < rows; ++r) {
        float* row = s + r * ld;
        R mv = V::set1(m[r]);
        for (int c = 0; c < full; c += V::W) mv = V::max(mv, V::load(row + c));
        float lanes[V::W];
        V::store(lanes, mv);
        float mx = lanes[0];
        for (int i = 1; i < V::W; ++i) mx = std::max(mx, lanes[i]);
        for (int c = full; c < cols; ++c) mx = std::max(mx, row[c]);
        const R mxv = V::set1(mx);
        R sum = V::zero();
        for (int c = 0; c < full; c += V::W) {
            const R e = exp2v<V>(V::sub(V::load(row + c), mxv));
            V::store(row + c, e);
            sum = V::add(sum, e);
        }
        V::store(lanes, sum);
        float total = 0;
        for (int i = 0; i < V::W; ++i) total += lanes[i];
        if (full < cols) {
            const int n = cols - full;
            V::store_n(row + full, exp2v<V>(V::sub(V::load_n(row + full, n), mxv)), n);
            for (int c = full; c < cols; ++c) total += row[c];
        }
        V::store(lanes, exp2v<V>(V::set1(m[r] - mx)));
        corr[r] = lanes[0];
        l[r] = l[r] * corr[r] + total;
        m[r] = mx;
    }
}

// The table of a SIMD ISA: register tiles of MR rows and NV vectors, the rest written
// once above. tile_bf16 and round_bf16 stay null (gemm_avx512bf16.cpp adds its own); the
// int8 tile is the generic one until the ISA's file sets its own.
template <class V, int MR, int NV>
IsaKernels simd_kernels(Isa isa) {
    return {
        .isa = isa,
        .mr = MR,
        .tile = tile<V, MR, NV>,
        .erf = erf_n<V>,
        .softmax_cols = softmax_cols<V>,
        .softmax_rows = softmax_rows<V>,
        .winograd_in = winograd_in<V>,
        .winograd_out = winograd_out<V>,
        .weighted_sums = weighted_sums<V>,
        .mr_i8 = 4,
        .i8_rows = I8Rows::s8,
        .tile_i8 = generic_tile_i8,
        .quantize_i8 = quantize_i8<V>,
    };
}

// Table t as ISA isa, with the int8 tile of ops struct I (MR rows x NV accumulators),
// which reads A in `form`.
template <class V, class I, int MR, int NV>
IsaKernels with_i8_tile(IsaKernels t, Isa isa, I8Rows form) {
    t.isa = isa;
    t.mr_i8 = MR;
    t.i8_rows = form;
    t.tile_i8 = tile_i8<V, I, MR, NV>;
    return t;
}

}  // namespace
}  // namespace nemo::kernels::detail
