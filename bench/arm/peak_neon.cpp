// BM_PeakFma's probe on AArch64 Advanced SIMD.
#include "bench/peak_probe.hpp"
#include "kernels/arm/neon_ops.hpp"

namespace nemo::bench {

double fma_probe_neon(int64_t rounds, float* sink) {
    return fma_chains<kernels::detail::Neon>(rounds, sink);
}

}  // namespace nemo::bench
