// BM_PeakFma's probe on AVX-512 (compiled with kernels/x86/gemm_avx512.cpp's flags).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // as gemm_avx512.cpp
#include "bench/peak_probe.hpp"
#include "kernels/x86/avx512_ops.hpp"

namespace nemo::bench {

double fma_probe_avx512(int64_t rounds, float* sink) {
    return fma_chains<kernels::detail::Avx512>(rounds, sink);
}

}  // namespace nemo::bench
