// BM_PeakFma's and BM_PeakI8's probes on AVX-512 (compiled with kernels/x86/gemm_avx512.cpp's
// flags): f32 FMAs, and vpmaddwd + vpaddd zmm as the int8 tile without VNNI runs them.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // as gemm_avx512.cpp
#include "bench/peak_probe.hpp"
#include "kernels/x86/avx512_ops.hpp"

namespace nemo::bench {

double fma_probe_avx512(int64_t rounds, float* sink) {
    return fma_chains<kernels::detail::Avx512>(rounds, sink);
}

double i8_probe_avx512(int64_t rounds, float* sink) {
    return dot_chains<kernels::detail::MaddAvx512, 12>(rounds, sink, _mm512_set1_epi16(3),
                                                       _mm512_set1_epi16(5), 32,
                                                       [](__m512i v) { asm volatile("" : "+v"(v)); return v; });
}

}  // namespace nemo::bench
