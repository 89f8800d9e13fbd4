// BM_PeakI8's probe on Armv8.2 dotprod (compiled with kernels/arm/gemm_neondot.cpp's
// flags): SDOT, 4 lanes x 4 multiply-adds.
#include "bench/peak_probe.hpp"
#include "kernels/arm/neon_ops.hpp"

namespace nemo::bench {

double i8_probe_neondot(int64_t rounds, float* sink) {
    return dot_chains<kernels::detail::DotNeon, 12>(rounds, sink, vdupq_n_s32(0x03030303),
                                                    vdupq_n_s32(0x05050505), 16, Keep{});
}

}  // namespace nemo::bench
