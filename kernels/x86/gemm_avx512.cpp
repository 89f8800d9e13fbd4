// AVX-512 kernels: a 14 x 32 register tile (28 zmm accumulators, 2 for B, 1 broadcast).
// int8 without VNNI: a 6 x 32 tile of vpmaddwd sums (avx512_ops.hpp's MaddAvx512; 24
// accumulators, 4 widened B, 1 broadcast A, 1 product).
// GCC 12 falsely flags the undefined source operands inside its AVX-512 intrinsics.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include "kernels/x86/avx512_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kMrI8 = 6;

}  // namespace

const IsaKernels& avx512_kernels() {
    static const IsaKernels k = with_i8_tile<Avx512, MaddAvx512, kMrI8, 4>(
        simd_kernels<Avx512, kAvx512Mr, 2>(Isa::avx512), Isa::avx512, I8Rows::s16);
    return k;
}

}  // namespace nemo::kernels::detail
