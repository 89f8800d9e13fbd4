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
    static const IsaKernels k = [] {
        IsaKernels t = simd_kernels<Avx512, kAvx512Mr, 2>(Isa::avx512);
        t.mr_i8 = kMrI8;
        t.i8_rows = I8Rows::s16;
        t.tile_i8 = tile_i8<Avx512, MaddAvx512, kMrI8, 4>;
        return t;
    }();
    return k;
}

}  // namespace nemo::kernels::detail
