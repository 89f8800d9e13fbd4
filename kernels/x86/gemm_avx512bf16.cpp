// AVX-512 BF16 kernels (vdpbf16ps: per float lane, the dot product of two bf16 pairs
// added to the lane in float). The same 14 x 32 tile as gemm_avx512.cpp: 28 accumulators,
// each B register 16 columns x one k pair of a bf16 panel, A broadcast one (p, p + 1)
// pair at a time. Everything else of this ISA's table is the AVX512-VNNI one.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include <cstring>

#include "kernels/x86/avx512_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

__m512bh as_bh(__m512i x) { return reinterpret_cast<__m512bh&>(x); }

template <int M>
void tile_bf16_m(const TileArgs& t) {
    __m512 acc[M][2];
#pragma GCC unroll 16
    for (int r = 0; r < M; ++r) acc[r][0] = acc[r][1] = _mm512_setzero_ps();
    const uint16_t* a = t.a16;
    const uint16_t* b = t.b16;
    const int64_t pairs = (t.kc + 1) / 2;  // an odd kc ends on A's and B's zero padding
    for (int64_t q = 0; q < pairs; ++q) {
        const __m512bh b0 = as_bh(_mm512_loadu_si512(b));
        const __m512bh b1 = as_bh(_mm512_loadu_si512(b + 2 * Avx512::W));
#pragma GCC unroll 16
        for (int r = 0; r < M; ++r) {
            int32_t pair;
            std::memcpy(&pair, a + r * t.a16_rstride + 2 * q, 4);
            const __m512bh ar = as_bh(_mm512_set1_epi32(pair));
            acc[r][0] = _mm512_dpbf16_ps(acc[r][0], ar, b0);
            acc[r][1] = _mm512_dpbf16_ps(acc[r][1], ar, b1);
        }
        b += 2 * kPanel;
    }
    store_tile<Avx512, M, 2>(t, acc);
}

struct Bf16Tile {
    template <int M>
    static void run(const TileArgs& t) { tile_bf16_m<M>(t); }
};

void round_bf16(const float* x, uint16_t* y, int64_t n) {
    int64_t i = 0;
    for (; i + 16 <= n; i += 16) {
        const __m256bh r = _mm512_cvtneps_pbh(_mm512_loadu_ps(x + i));
        _mm256_storeu_si256(reinterpret_cast<__m256i*>(y + i), reinterpret_cast<const __m256i&>(r));
    }
    if (i < n) {
        const __mmask16 k = __mmask16((1u << (n - i)) - 1u);
        const __m256bh r = _mm512_cvtneps_pbh(_mm512_maskz_loadu_ps(k, x + i));
        _mm256_mask_storeu_epi16(y + i, k, reinterpret_cast<const __m256i&>(r));
    }
}

}  // namespace

const IsaKernels& avx512_bf16_kernels() {
    static const IsaKernels k = [] {
        IsaKernels t = avx512_vnni_kernels();
        t.isa = Isa::avx512_bf16;
        t.tile_bf16 = panel_tile<Bf16Tile, kAvx512Mr, kPanel>;
        t.round_bf16 = round_bf16;
        return t;
    }();
    return k;
}

}  // namespace nemo::kernels::detail
