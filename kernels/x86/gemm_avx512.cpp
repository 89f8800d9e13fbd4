// AVX-512 kernels: a 14 x 32 register tile (28 zmm accumulators, 2 for B, 1 broadcast).
// GCC 12 falsely flags the undefined source operand inside its AVX-512 intrinsics.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include "kernels/x86/avx512_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
const IsaKernels& avx512_kernels() {
    static const IsaKernels k = simd_kernels<Avx512, kAvx512Mr, 2>(Isa::avx512);
    return k;
}

}  // namespace nemo::kernels::detail
