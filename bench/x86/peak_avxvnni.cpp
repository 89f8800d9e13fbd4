// BM_PeakI8's probe on AVX-VNNI (compiled with kernels/x86/gemm_avxvnni.cpp's flags):
// vpdpbusd ymm, 8 lanes x 4 multiply-adds.
#include "bench/peak_probe.hpp"
#include "kernels/x86/avx2_ops.hpp"

namespace nemo::bench {

double i8_probe_avxvnni(int64_t rounds, float* sink) {
    return dot_chains<kernels::detail::Vnni256, 12>(rounds, sink, _mm256_set1_epi8(3),
                                                    _mm256_set1_epi8(5), 32, Keep{});
}

}  // namespace nemo::bench
