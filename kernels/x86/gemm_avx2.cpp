// AVX2 kernels: a 6 x 16 register tile (12 ymm accumulators, 2 for B, 1 broadcast),
// run over the two halves of each 32-wide panel.
#include "kernels/x86/avx2_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kMr = 6;

}  // namespace

const IsaKernels& avx2_kernels() {
    static const IsaKernels k = simd_kernels<Avx2, kMr, 2>(Isa::avx2);
    return k;
}

}  // namespace nemo::kernels::detail
