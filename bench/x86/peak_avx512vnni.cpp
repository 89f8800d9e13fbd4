// BM_PeakI8's probe on AVX512-VNNI (compiled with kernels/x86/gemm_avx512vnni.cpp's
// flags): vpdpbusd zmm, 16 lanes x 4 multiply-adds.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // as gemm_avx512.cpp
#include "bench/peak_probe.hpp"
#include "kernels/x86/avx512_ops.hpp"

namespace nemo::bench {

double i8_probe_avx512vnni(int64_t rounds, float* sink) {
    return dot_chains<kernels::detail::Vnni512, 12>(rounds, sink, _mm512_set1_epi8(3),
                                                    _mm512_set1_epi8(5), 64, Keep{});
}

}  // namespace nemo::bench
