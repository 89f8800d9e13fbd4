// AVX2 kernels: a 6 x 16 register tile (12 ymm accumulators, 2 for B, 1 broadcast),
// run over the two halves of each 32-wide panel. int8 (no VNNI): a 6 x 8 tile of
// vpmaddwd sums (avx2_ops.hpp's MaddAvx2; 12 accumulators, 2 widened B, 1 broadcast
// A, 1 product) over the four 8-column slices of a panel.
#include "kernels/x86/avx2_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kMr = 6, kMrI8 = 6;

}  // namespace

const IsaKernels& avx2_kernels() {
    static const IsaKernels k = with_i8_tile<Avx2, MaddAvx2, kMrI8, 2>(
        simd_kernels<Avx2, kMr, 2>(Isa::avx2), Isa::avx2, I8Rows::s16);
    return k;
}

}  // namespace nemo::kernels::detail
