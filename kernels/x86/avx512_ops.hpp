#pragma once
// The AVX-512 vector operations of the kernels written once in simd_kernels.hpp, and the
// int8 ops structs of AVX-512 (MaddAvx512) and AVX512-VNNI (Vnni512, where compiled with
// -mavx512vnni), shared by gemm_avx512.cpp, gemm_avx512vnni.cpp, gemm_avx512bf16.cpp and
// their peak probes (each compiled with its own flags; internal linkage, so the copies
// never merge).
#include <immintrin.h>

#include <cstdint>

namespace nemo::kernels::detail {
namespace {

// Rows of the register tile: 28 zmm accumulators, 2 for B, 1 broadcast (of 32).
constexpr int kAvx512Mr = 14;

struct Avx512 {
    using reg = __m512;
    static constexpr int W = 16;
    static __mmask16 mask(int n) { return __mmask16((1u << n) - 1u); }
    static reg zero() { return _mm512_setzero_ps(); }
    static reg set1(float x) { return _mm512_set1_ps(x); }
    static reg load(const float* p) { return _mm512_loadu_ps(p); }
    static void store(float* p, reg v) { _mm512_storeu_ps(p, v); }
    static reg load_n(const float* p, int n) {
        return n >= W ? _mm512_loadu_ps(p) : _mm512_maskz_loadu_ps(mask(n), p);
    }
    static void store_n(float* p, reg v, int n) {
        if (n >= W) _mm512_storeu_ps(p, v);
        else _mm512_mask_storeu_ps(p, mask(n), v);
    }
    static reg add(reg a, reg b) { return _mm512_add_ps(a, b); }
    static reg sub(reg a, reg b) { return _mm512_sub_ps(a, b); }
    static reg mul(reg a, reg b) { return _mm512_mul_ps(a, b); }
    static reg div(reg a, reg b) { return _mm512_div_ps(a, b); }
    static reg fmadd(reg a, reg b, reg c) { return _mm512_fmadd_ps(a, b, c); }
    static reg fmsub(reg a, reg b, reg c) { return _mm512_fmsub_ps(a, b, c); }
    static reg fnmadd(reg a, reg b, reg c) { return _mm512_fnmadd_ps(a, b, c); }
    static reg min(reg a, reg b) { return _mm512_min_ps(a, b); }
    static reg max(reg a, reg b) { return _mm512_max_ps(a, b); }
    static reg abs(reg a) { return _mm512_abs_ps(a); }
    static reg round(reg a) {
        return _mm512_roundscale_ps(a, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    }
    // a * 2^n for integral n in the normal range.
    static reg scale_pow2(reg a, reg n) {
        const __m512i e = _mm512_slli_epi32(_mm512_cvtps_epi32(n), 23);
        return _mm512_castsi512_ps(_mm512_add_epi32(_mm512_castps_si512(a), e));
    }
    static reg copysign(reg mag, reg sign) {
        const __m512i s = _mm512_set1_epi32(int(0x80000000u));
        return _mm512_castsi512_ps(_mm512_ternarylogic_epi32(
            _mm512_castps_si512(mag), _mm512_castps_si512(sign), s, 0xD8));  // bit = s ? sign : mag
    }
    // The even / odd k of W bf16 pairs (a bf16 panel row), widened exactly.
    static reg bf16_even(const uint16_t* p) {
        return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_loadu_si512(p), 16));
    }
    static reg bf16_odd(const uint16_t* p) {
        return _mm512_castsi512_ps(
            _mm512_and_si512(_mm512_loadu_si512(p), _mm512_set1_epi32(int(0xffff0000u))));
    }
    // a < b ? x : y
    static reg select_lt(reg a, reg b, reg x, reg y) {
        return _mm512_mask_blend_ps(_mm512_cmp_ps_mask(a, b, _CMP_LT_OQ), y, x);
    }
    // The first n of integral q in [-127, 255] as bytes (the low byte of each: int8 or
    // uint8), or q in the int16 range as int16.
    static void store_i8(uint8_t* p, reg q, int n) {
        _mm512_mask_cvtepi32_storeu_epi8(p, mask(n), _mm512_cvtps_epi32(q));
    }
    static void store_i16(int16_t* p, reg q, int n) {
        _mm512_mask_cvtepi32_storeu_epi16(p, mask(n), _mm512_cvtps_epi32(q));
    }
};

// int8 products without VNNI (the I8Rows::s16 form, tile_i8_m's ops struct): vpmaddwd
// multiplies A's int16 values by B's bytes widened to int16 and adds adjacent pairs into
// int32 lanes, so one accumulator holds 8 columns, two lanes (k pairs) each, added at the
// store. Exact: |pair sum| <= 2 * 128 * 128 = 32768 fits an int32 lane; vpmaddwd only
// wraps for two products of -32768 * -32768, which int8 operands cannot produce.
struct MaddAvx512 {
    using acc = __m512i;
    static constexpr int C = 8, P = 2, bytes = 2;
    static acc zero() { return _mm512_setzero_si512(); }
    static acc load_b(const int8_t* p) {
        return _mm512_cvtepi8_epi16(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)));
    }
    static acc bcast_a(const uint8_t* p) {
        int64_t v;
        __builtin_memcpy(&v, p, 8);
        return _mm512_set1_epi64(v);
    }
    static acc dot(acc c, acc a, acc b) { return _mm512_add_epi32(c, _mm512_madd_epi16(a, b)); }
    // Lanes 2j and 2j + 1 of a[0], a[1] (16 columns) are column j's two halves.
    static __m512 sums(const acc* a, const int32_t*, int, int) {
        const __m512i even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        const __m512i odd = _mm512_add_epi32(even, _mm512_set1_epi32(1));
        return _mm512_cvtepi32_ps(_mm512_add_epi32(_mm512_permutex2var_epi32(a[0], even, a[1]),
                                                   _mm512_permutex2var_epi32(a[0], odd, a[1])));
    }
};

#if defined(__AVX512VNNI__)
// int8 products by vpdpbusd (the I8Rows::u8 form; kernels/x86/gemm_avx512vnni.cpp): per
// int32 lane, the dot product of 4 unsigned bytes of A (q + 128) by 4 signed bytes of B,
// added without saturation; 16 columns per accumulator; the store subtracts 128 * the
// columns' sums of B.
struct Vnni512 {
    using acc = __m512i;
    static constexpr int C = 16, P = 1, bytes = 1;
    static acc zero() { return _mm512_setzero_si512(); }
    static acc load_b(const int8_t* p) { return _mm512_loadu_si512(p); }
    static acc bcast_a(const uint8_t* p) {
        int32_t v;
        __builtin_memcpy(&v, p, 4);
        return _mm512_set1_epi32(v);
    }
    static acc dot(acc c, acc a, acc b) { return _mm512_dpbusd_epi32(c, a, b); }
    static __m512 sums(const acc* a, const int32_t* colsum, int col, int n) {
        const __m512i cs = _mm512_maskz_loadu_epi32(Avx512::mask(n), colsum + col);
        return _mm512_cvtepi32_ps(_mm512_sub_epi32(a[0], _mm512_slli_epi32(cs, 7)));
    }
};
#endif

}  // namespace
}  // namespace nemo::kernels::detail
