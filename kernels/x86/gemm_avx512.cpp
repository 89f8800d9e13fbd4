// AVX-512 kernels: a 14 x 32 register tile (28 zmm accumulators, 2 for B, 1 broadcast).
// GCC 12 falsely flags the undefined source operand inside its AVX-512 intrinsics.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include "kernels/x86/avx512_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
const IsaKernels& avx512_kernels() {
    static const IsaKernels k{
        .isa = Isa::avx512,
        .mr = kAvx512Mr,
        .tile = tile<Avx512, kAvx512Mr, 2>,
        .erf = erf_n<Avx512>,
        .softmax_cols = softmax_cols<Avx512>,
        .softmax_rows = softmax_rows<Avx512>,
        .winograd_in = winograd_in<Avx512>,
        .winograd_out = winograd_out<Avx512>,
        .weighted_sums = weighted_sums<Avx512>,
    };
    return k;
}

}  // namespace nemo::kernels::detail
