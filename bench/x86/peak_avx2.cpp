// BM_PeakFma's and BM_PeakI8's probes on AVX2 (compiled with -mavx2 -mfma, as
// kernels/x86/gemm_avx2.cpp): f32 FMAs, and vpmaddwd + vpaddd as the int8 tile runs them.
#include "bench/peak_probe.hpp"
#include "kernels/x86/avx2_ops.hpp"

namespace nemo::bench {

double fma_probe_avx2(int64_t rounds, float* sink) {
    return fma_chains<kernels::detail::Avx2>(rounds, sink);
}

double i8_probe_avx2(int64_t rounds, float* sink) {
    // 6 chains of products of 6 opaque registers: 13 of AVX2's 16 ymm.
    return dot_chains<kernels::detail::MaddAvx2, 6>(rounds, sink, _mm256_set1_epi16(3),
                                                    _mm256_set1_epi16(5), 16,
                                                    [](__m256i v) { asm volatile("" : "+x"(v)); return v; });
}

}  // namespace nemo::bench
