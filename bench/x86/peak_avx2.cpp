// BM_PeakFma's probe on AVX2 (compiled with -mavx2 -mfma, as kernels/x86/gemm_avx2.cpp).
#include "bench/peak_probe.hpp"
#include "kernels/x86/avx2_ops.hpp"

namespace nemo::bench {

double fma_probe_avx2(int64_t rounds, float* sink) {
    return fma_chains<kernels::detail::Avx2>(rounds, sink);
}

}  // namespace nemo::bench
