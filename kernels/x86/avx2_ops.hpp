#pragma once
// The AVX2 vector operations of the kernels written once in simd_kernels.hpp, and the int8
// ops structs of AVX2 (MaddAvx2) and AVX-VNNI (Vnni256, where compiled with -mavxvnni), for
// gemm_avx2.cpp, gemm_avxvnni.cpp and the benchmarks' peak probes (bench/x86/peak_avx2.cpp,
// peak_avxvnni.cpp), each compiled with its ISA's flags; internal linkage, so no copy
// merges with another ISA's.
#include <immintrin.h>

#include <cstdint>

namespace nemo::kernels::detail {
namespace {

struct Avx2 {
    using reg = __m256;
    static constexpr int W = 8;
    static __m256i mask(int n) {
        return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    }
    static reg zero() { return _mm256_setzero_ps(); }
    static reg set1(float x) { return _mm256_set1_ps(x); }
    static reg load(const float* p) { return _mm256_loadu_ps(p); }
    static void store(float* p, reg v) { _mm256_storeu_ps(p, v); }
    static reg load_n(const float* p, int n) {
        return n >= W ? _mm256_loadu_ps(p) : _mm256_maskload_ps(p, mask(n));
    }
    static void store_n(float* p, reg v, int n) {
        if (n >= W) _mm256_storeu_ps(p, v);
        else _mm256_maskstore_ps(p, mask(n), v);
    }
    static reg add(reg a, reg b) { return _mm256_add_ps(a, b); }
    static reg sub(reg a, reg b) { return _mm256_sub_ps(a, b); }
    static reg mul(reg a, reg b) { return _mm256_mul_ps(a, b); }
    static reg div(reg a, reg b) { return _mm256_div_ps(a, b); }
    static reg fmadd(reg a, reg b, reg c) { return _mm256_fmadd_ps(a, b, c); }
    static reg fmsub(reg a, reg b, reg c) { return _mm256_fmsub_ps(a, b, c); }
    static reg fnmadd(reg a, reg b, reg c) { return _mm256_fnmadd_ps(a, b, c); }
    static reg min(reg a, reg b) { return _mm256_min_ps(a, b); }
    static reg max(reg a, reg b) { return _mm256_max_ps(a, b); }
    static reg abs(reg a) { return _mm256_andnot_ps(_mm256_set1_ps(-0.0f), a); }
    static reg round(reg a) {
        return _mm256_round_ps(a, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    }
    // a * 2^n for integral n in the normal range.
    static reg scale_pow2(reg a, reg n) {
        const __m256i e = _mm256_slli_epi32(_mm256_cvtps_epi32(n), 23);
        return _mm256_castsi256_ps(_mm256_add_epi32(_mm256_castps_si256(a), e));
    }
    static reg copysign(reg mag, reg sign) {
        const reg s = _mm256_set1_ps(-0.0f);
        return _mm256_or_ps(_mm256_andnot_ps(s, mag), _mm256_and_ps(s, sign));
    }
    // The even / odd k of W bf16 pairs (a bf16 panel row), widened exactly.
    static reg bf16_even(const uint16_t* p) {
        return _mm256_castsi256_ps(
            _mm256_slli_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)), 16));
    }
    static reg bf16_odd(const uint16_t* p) {
        return _mm256_castsi256_ps(
            _mm256_and_si256(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(p)),
                             _mm256_set1_epi32(int(0xffff0000u))));
    }
    // a < b ? x : y
    static reg select_lt(reg a, reg b, reg x, reg y) {
        return _mm256_blendv_ps(y, x, _mm256_cmp_ps(a, b, _CMP_LT_OQ));
    }
    // The first n of integral q in [-127, 255] as bytes (the low byte of each: int8 or
    // uint8), or q in the int16 range as int16.
    static void store_i8(uint8_t* p, reg q, int n) {
        const __m256i low = _mm256_shuffle_epi8(
            _mm256_cvtps_epi32(q), _mm256_setr_epi8(0, 4, 8, 12, -1, -1, -1, -1, -1, -1, -1, -1, -1,
                                                    -1, -1, -1, 0, 4, 8, 12, -1, -1, -1, -1, -1,
                                                    -1, -1, -1, -1, -1, -1, -1));
        const __m128i b = _mm_unpacklo_epi32(_mm256_castsi256_si128(low),
                                             _mm256_extracti128_si256(low, 1));
        if (n >= W) return _mm_storel_epi64(reinterpret_cast<__m128i*>(p), b);
        uint8_t t[16];
        _mm_storeu_si128(reinterpret_cast<__m128i*>(t), b);
        __builtin_memcpy(p, t, size_t(n));
    }
    static void store_i16(int16_t* p, reg q, int n) {
        const __m256i v = _mm256_cvtps_epi32(q);
        const __m128i h = _mm_packs_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
        if (n >= W) return _mm_storeu_si128(reinterpret_cast<__m128i*>(p), h);
        int16_t t[8];
        _mm_storeu_si128(reinterpret_cast<__m128i*>(t), h);
        __builtin_memcpy(p, t, size_t(n) * 2);
    }
};

// int8 products without VNNI (the I8Rows::s16 form, tile_i8_m's ops struct). Not
// vpmaddubsw: its int16 pair sums saturate (2 * 255 * 127 > 32767). vpmaddwd instead
// multiplies A's int16 values (4 k broadcast as 64 bits) by B's bytes widened to int16
// (vpmovsxbw: 4 columns x 4 k) and adds adjacent pairs into int32 lanes, so one
// accumulator holds 4 columns, two lanes (k pairs) each, added at the store. Exact:
// |pair sum| <= 2 * 128 * 128 = 32768 fits an int32 lane; vpmaddwd only wraps for two
// products of -32768 * -32768, which int8 operands cannot produce; the int32 sums over k
// are bounded by PackedWeights' k limit.
struct MaddAvx2 {
    using acc = __m256i;
    static constexpr int C = 4, P = 2, bytes = 2;
    static acc zero() { return _mm256_setzero_si256(); }
    static acc load_b(const int8_t* p) {
        return _mm256_cvtepi8_epi16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p)));
    }
    static acc bcast_a(const uint8_t* p) {
        int64_t v;
        __builtin_memcpy(&v, p, 8);
        return _mm256_set1_epi64x(v);
    }
    static acc dot(acc c, acc a, acc b) { return _mm256_add_epi32(c, _mm256_madd_epi16(a, b)); }
    // a[0] holds columns 0-3 as lanes (0 0 1 1 | 2 2 3 3), a[1] columns 4-7: vphaddd per
    // 128-bit half gives (0 1 4 5 | 2 3 6 7), put in order by 64-bit pairs.
    static __m256 sums(const acc* a, const int32_t*, int, int) {
        const __m256i h = _mm256_hadd_epi32(a[0], a[1]);
        return _mm256_cvtepi32_ps(_mm256_permute4x64_epi64(h, _MM_SHUFFLE(3, 1, 2, 0)));
    }
};

#if defined(__AVXVNNI__)
// int8 products by AVX-VNNI's vpdpbusd (ymm), as avx512_ops.hpp's Vnni512: the u8 form,
// 8 columns per accumulator (kernels/x86/gemm_avxvnni.cpp).
struct Vnni256 {
    using acc = __m256i;
    static constexpr int C = 8, P = 1, bytes = 1;
    static acc zero() { return _mm256_setzero_si256(); }
    static acc load_b(const int8_t* p) {
        return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
    }
    static acc bcast_a(const uint8_t* p) {
        int32_t v;
        __builtin_memcpy(&v, p, 4);
        return _mm256_set1_epi32(v);
    }
    static acc dot(acc c, acc a, acc b) { return _mm256_dpbusd_avx_epi32(c, a, b); }
    static __m256 sums(const acc* a, const int32_t* colsum, int col, int n) {
        const __m256i cs = _mm256_maskload_epi32(colsum + col, Avx2::mask(n));
        return _mm256_cvtepi32_ps(_mm256_sub_epi32(a[0], _mm256_slli_epi32(cs, 7)));
    }
};
#endif

}  // namespace
}  // namespace nemo::kernels::detail
