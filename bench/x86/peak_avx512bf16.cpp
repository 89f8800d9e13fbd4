// BM_PeakBf16's probe on AVX-512 BF16 (compiled with kernels/x86/gemm_avx512bf16.cpp's
// flags): as fma_chains, 12 independent chains, each vdpbf16ps 2 multiply-adds per lane.
#include <immintrin.h>

#include "bench/peak_probe.hpp"

namespace nemo::bench {

double bf16_probe_avx512bf16(int64_t rounds, float* sink) {
    constexpr int kChains = 12, kLanes = 16;
    __m512 acc[kChains];
    for (int i = 0; i < kChains; ++i) acc[i] = _mm512_set1_ps(float(i) * 1e-3f);
    const __m512bh x = _mm512_cvtne2ps_pbh(_mm512_set1_ps(0.999f), _mm512_set1_ps(1e-3f));
    for (int64_t r = 0; r < rounds; ++r) {
#pragma GCC unroll 16
        for (int i = 0; i < kChains; ++i) acc[i] = _mm512_dpbf16_ps(acc[i], x, x);
    }
    __m512 sum = _mm512_setzero_ps();
    for (int i = 0; i < kChains; ++i) sum = _mm512_add_ps(sum, acc[i]);
    float lanes[kLanes];
    _mm512_storeu_ps(lanes, sum);
    *sink = lanes[0];
    return 4.0 * kChains * kLanes * double(rounds);
}

}  // namespace nemo::bench
