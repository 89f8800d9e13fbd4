// AVX-512 kernels: a 14 x 32 register tile (28 zmm accumulators, 2 for B, 1 broadcast).
// GCC 12 falsely flags the undefined source operand inside its AVX-512 intrinsics.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <immintrin.h>

#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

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
    // a < b ? x : y
    static reg select_lt(reg a, reg b, reg x, reg y) {
        return _mm512_mask_blend_ps(_mm512_cmp_ps_mask(a, b, _CMP_LT_OQ), y, x);
    }
};

constexpr int kMr = 14;

}  // namespace

const IsaKernels& avx512_kernels() {
    static const IsaKernels k{Isa::avx512, kMr, tile<Avx512, kMr, 2>, erf_n<Avx512>,
                              softmax_cols<Avx512>, fma_peak<Avx512>};
    return k;
}

}  // namespace nemo::kernels::detail
