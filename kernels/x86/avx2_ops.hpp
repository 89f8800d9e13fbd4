#pragma once
// The AVX2 vector operations of the kernels written once in simd_kernels.hpp, for
// gemm_avx2.cpp and the benchmarks' AVX2 peak probe (bench/x86/peak_avx2.cpp), each
// compiled with -mavx2 -mfma; internal linkage, so no copy merges with another ISA's.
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
};

}  // namespace
}  // namespace nemo::kernels::detail
