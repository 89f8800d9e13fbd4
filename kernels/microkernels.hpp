#pragma once
// Private to kernels/: the per-ISA function table that dispatch.cpp fills once and the
// ISA-free drivers (gemm.cpp, attention.cpp) call. Nothing above this table sees an
// intrinsic; each ISA's .cpp only implements the few entries below.
#include <cstdint>

#include "kernels/dispatch.hpp"
#include "kernels/types.hpp"

namespace nemo::kernels::detail {

// B panels are kPanel (kernels/types.hpp) columns wide on every ISA.
// A 16-bit (bf16) B panel holds pairs of consecutive k: element (p, j) of the panel is
// b16[(p / 2) * 2 * kPanel + 2 * j + p % 2], k padded with zeros to an even count. One
// 32-bit lane is then a (p, p + 1) pair, the operand layout of the bf16 dot-product
// instructions (vdpbf16ps, BFDOT), and widening a lane to two floats is two bit
// operations (bf16 is the upper half of a float), so every ISA reads the same panels.
inline int64_t bf16_panel_k(int64_t k) { return (k + 1) / 2 * 2; }

// An int8 B panel (Precision::int8 weights) holds groups of 4 consecutive k: element (p, j)
// of the panel is b8[(p / 4) * 4 * kPanel + 4 * j + p % 4], k padded with zeros to a
// multiple of 4. One 32-bit lane is then a (p .. p + 3) group, the operand layout of the
// 8-bit dot-product instructions (vpdpbusd, SDOT). Values are in [-127, 127] (symmetric).
inline int64_t i8_panel_k(int64_t k) { return (k + 3) / 4 * 4; }

// The form in which an ISA's tile_i8 reads its int8 A rows (quantize_i8 writes it): the
// row's values q in [-127, 127] as int8 (s8), as uint8 q + 128 (u8: the unsigned operand of
// vpdpbusd; the tile subtracts 128 * the column sums of B), or widened to int16 (s16: the
// operand of vpmaddwd). Rows hold i8_panel_k(k) values, zeros (q = 0) past k.
enum class I8Rows { s8, u8, s16 };
inline int i8_rows_bytes(I8Rows form) { return form == I8Rows::s16 ? 2 : 1; }

// One register tile: C[m, n] (+)= A[m, kc] B[kc, n], m <= mr, n <= kPanel.
// A element (p, r) is a[p * a_stride + r * a_rstride] (packed panels: a_stride == mr,
// a_rstride == 1; a row-major matrix read in place: a_stride == 1, a_rstride == ld).
// B element (p, j) is b[p * b_stride + j]; only columns j < n are read, so B may be a
// matrix read in place as well as a zero-padded panel.
struct TileArgs {
    int64_t kc = 0;
    const float* a = nullptr;
    int64_t a_stride = 0;
    int64_t a_rstride = 1;
    const float* b = nullptr;
    int64_t b_stride = kPanel;
    // When set, B is this bf16 panel instead of b (b_stride unused), read from k pair
    // kc0 / 2 on (the tile's first k must be even).
    const uint16_t* b16 = nullptr;
    // tile_bf16 only: A as bf16, element (p, r) at a16[r * a16_rstride + p], each row
    // padded with a zero to an even kc (a and the strides above unused).
    const uint16_t* a16 = nullptr;
    int64_t a16_rstride = 0;
    // tile_i8 only (int8 arithmetic, int32 sums over the whole kc, which the driver does not
    // split): A as int8 rows in the ISA's I8Rows form, element (p, r) at element
    // r * a8_rstride + p of a8 (elements of i8_rows_bytes(form) bytes); B the int8 panel b8
    // (layout above), kc rounded up to a multiple of 4 by the padding of both. The int32
    // sum acc[r][j] = sum_p A(p, r) B(p, j) (the u8 form corrected with b_colsum[j], the
    // sum over k of B's column j) becomes float(acc) * a_scale[r] * b_scale[j], the value
    // the epilogue below (accumulate, bias, act, residual) then sees as AB.
    const void* a8 = nullptr;
    int64_t a8_rstride = 0;
    I8Rows i8_form = I8Rows::s8;  // a8's form: the ISA's i8_rows (the generic tile reads any)
    const int8_t* b8 = nullptr;
    const float* a_scale = nullptr;   // [m]: the rows' scales
    const float* b_scale = nullptr;   // [n]: the columns' scales
    const int32_t* b_colsum = nullptr;  // [n]
    float* c = nullptr;
    int64_t ldc = 0;
    int m = 0, n = 0;
    // accumulate: C = C * row_scale[r] (1 when null) + AB; otherwise C = AB.
    bool accumulate = false;
    const float* row_scale = nullptr;
    // Applied after the accumulation, in this order; bias is indexed by column,
    // residual is [m, n] with row stride ldr (it may alias c).
    const float* bias = nullptr;
    Epilogue act = Epilogue::none;
    const float* residual = nullptr;
    int64_t ldr = 0;
};

// Filled by name (designated initializers: generic/gemm_generic.cpp, and simd_kernels in
// x86/simd_kernels.hpp for the SIMD ISAs), so that two entries of one signature
// (softmax_cols, softmax_rows) cannot trade places unnoticed; an entry left out is null.
struct IsaKernels {
    Isa isa;
    int mr;  // rows of the register tile
    // f32 arithmetic; B f32 or a bf16 panel (t.b16), widened exactly in the kernel.
    void (*tile)(const TileArgs& t);
    // bf16 arithmetic (t.a16 x t.b16, f32 accumulation) where the CPU has a bf16 dot
    // product; null otherwise (callers then widen: tile with f32 A).
    void (*tile_bf16)(const TileArgs& t);
    // y = x rounded to bf16 (nearest even) over n values, where tile_bf16 is; null otherwise.
    // Subnormals may flush to zero, as tile_bf16's dot products treat them.
    void (*round_bf16)(const float* x, uint16_t* y, int64_t n);
    // y = erf(x) over n floats (y may alias x); within ~1e-6 relative of std::erf.
    void (*erf)(const float* x, float* y, int64_t n);
    // Online-softmax step over the columns of s[rows, cols] (row stride ld), in the
    // base-2 domain: per column c, m_new = max(m[c], max_r s[r, c]); s = 2^(s - m_new);
    // corr[c] = 2^(m[c] - m_new); l[c] = l[c] * corr[c] + sum_r s[r, c]; m[c] = m_new.
    void (*softmax_cols)(float* s, int64_t ld, int rows, int cols, float* m, float* l,
                         float* corr);
    // The same along the rows: per row r, m_new = max(m[r], max_c s[r, c]); s = 2^(s -
    // m_new); corr[r] = 2^(m[r] - m_new); l[r] = l[r] * corr[r] + sum_c s[r, c].
    void (*softmax_rows)(float* s, int64_t ld, int rows, int cols, float* m, float* l,
                         float* corr);
    // Winograd F(m x m, 3x3) tile transforms (kernels/winograd.cpp) over c channels, m = 2
    // or 4, a = m + 2, element k = row * side + col of a tile. Input: v + k * ldv gets
    // (B^T d B)[k] for the a x a tile whose element k is the c floats at d[k] (null: zeros),
    // relu'd first when relu_input.
    void (*winograd_in)(int m, const float* const* d, bool relu_input, int64_t c, float* v,
                        int64_t ldv);
    // Output: y[k] (null: outside the image) = ep((A^T M A)[k] + bias) + residual[k] (when
    // residual is not null) for the m x m tile, M's element k being the c floats at
    // mo + k * ldm; ep is none or relu.
    void (*winograd_out)(int m, const float* mo, int64_t ldm, int64_t c, const float* bias,
                         Epilogue ep, float* const* y, const float* const* residual);
    // Weighted sums of taps (resampling, kernels/resample.cpp): for r < count, over n floats,
    // out[r * ldo + i] = base[i] + w[r * taps] src[off[r * taps] + i] + ... (the taps of r in
    // order), each product rounded and then added (no fused multiply-add: resampling keeps
    // torch's arithmetic); without base, the sum starts from the first product. relu:
    // max(sum, 0) last.
    void (*weighted_sums)(float* out, int64_t ldo, int64_t count, const float* base,
                          const float* src, const int64_t* off, const float* w, int taps,
                          int64_t n, bool relu);
    // int8 arithmetic (Precision::int8), on every ISA: rows of its register tile, the form
    // of A it reads, the tile (t.a8 x t.b8, int32 sums) and the row quantizer.
    int mr_i8;
    I8Rows i8_rows;
    void (*tile_i8)(const TileArgs& t);
    // One row of n floats quantized symmetrically: with amax = max |x|, scale = amax / 127
    // and q = x * (127 / amax) rounded to nearest even, clamped to [-127, 127] (q = 0 and
    // scale 0 for an all-zero row); q written in `form` at dst, then q = 0 up to n_pad.
    // Returns the scale. Every ISA computes the same q bit for bit.
    float (*quantize_i8)(const float* x, int64_t n, int64_t n_pad, void* dst, I8Rows form);
};

// Packs alpha * op(B)[k, n], element (p, j) = b[p * sp + j * sj], into ceil(n / 32)
// panels of k x kPanel floats at dst (panel q at dst + q * k * kPanel), zero past n.
// OpenMP-parallel over panels (serial when called inside a parallel region).
void pack_b(const float* b, int64_t sp, int64_t sj, int64_t k, int64_t n, float alpha,
            float* dst);

// The same (alpha = 1) into bf16 panels (layout above: ceil(n / 32) panels of
// bf16_panel_k(k) x kPanel), each value rounded to the nearest bf16, ties to even.
void pack_b16(const float* b, int64_t sp, int64_t sj, int64_t k, int64_t n, uint16_t* dst);

// The generic int8 kernels, which SIMD tables without their own take.
void generic_tile_i8(const TileArgs& t);
float generic_quantize_i8(const float* x, int64_t n, int64_t n_pad, void* dst, I8Rows form);

// The table of the active ISA (set by set_isa or chosen from the CPU at first use).
const IsaKernels& active_kernels();

const IsaKernels& generic_kernels();
#if NEMO_X86
const IsaKernels& avx2_kernels();
const IsaKernels& avx2_vnni_kernels();
const IsaKernels& avx512_kernels();
const IsaKernels& avx512_vnni_kernels();
const IsaKernels& avx512_bf16_kernels();
#endif
#if NEMO_ARM
const IsaKernels& neon_kernels();
const IsaKernels& neon_dotprod_kernels();
#endif

// Winograd F(m, 3) (Lavin & Gray): B^T [a x a] and A^T [m x a], a = m + 2, row-major;
// small integers, exact in float. (G, applied to the weights at pack time, is in
// kernels/winograd.cpp.)
template <int M>
struct WinogradMatrices;
template <>
struct WinogradMatrices<2> {
    static constexpr int m = 2, a = 4;
    static constexpr float bt[16] = {1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 1, 0, 0, 1, 0, -1};
    static constexpr float at[8] = {1, 1, 1, 0, 0, 1, -1, -1};
};
template <>
struct WinogradMatrices<4> {
    static constexpr int m = 4, a = 6;
    static constexpr float bt[36] = {4, 0, -5, 0, 1, 0,  0, -4, -4, 1, 1, 0,  0, 4, -4, -1, 1, 0,
                                     0, -2, -1, 2, 1, 0, 0, 2, -1, -2, 1, 0,  0, 4, 0, -5, 0, 1};
    static constexpr float at[24] = {1, 1, 1, 1, 1, 0,  0, 1, -1, 2, -2, 0,
                                     0, 1, 1, 4, 4, 0,  0, 1, -1, 8, -8, 1};
};

// Polynomials shared by every ISA's math, fitted by relative-weighted least squares in
// double on Chebyshev nodes (numpy), lowest power first; errors measured in float Horner.
// erf: |x| < 1:       erf(x) = x * P(x^2)                          (P rel. err 1.5e-7)
//      1 <= |x| < 4:  erf(|x|) = 1 - exp(-x^2) * Q(1 / (1 + |x|/2))  (Q rel. err 2.7e-7)
//      |x| >= 4:      erf = +-1 (erfc(4) = 1.5e-8 is below half an ulp of 1).
inline constexpr float kErfP[] = {1.128379147e+00f, -3.761239068e-01f, 1.128057888e-01f,
                                  -2.672089360e-02f, 4.927419853e-03f, -5.667995187e-04f};
inline constexpr float kErfcQ[] = {5.148069708e-04f, 2.747943767e-01f, 3.246230794e-01f,
                                   1.185874309e-01f, 3.770227134e-01f, -3.545183475e-02f,
                                   -6.090002513e-02f};
// 2^f for f in [-0.5, 0.5] (rel. err 1.0e-7); exp2(y) = 2^round(y) * 2^(y - round(y)).
inline constexpr float kExp2[] = {1.000000001e+00f, 6.931472056e-01f, 2.402264661e-01f,
                                  5.550328998e-02f, 9.618519534e-03f, 1.339986036e-03f,
                                  1.533757682e-04f};
inline constexpr float kLog2e = 1.44269504088896341f;
// exp2 arguments are clamped here so 2^n stays a normal float (softmax scores may be -inf).
inline constexpr float kExp2Min = -126.0f, kExp2Max = 127.0f;

}  // namespace nemo::kernels::detail
