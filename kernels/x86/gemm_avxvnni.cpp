// AVX-VNNI kernels: the AVX2 table with int8 products by the VEX form of vpdpbusd (ymm),
// in the scheme of gemm_avx512vnni.cpp (A as q + 128, the store subtracting 128 * B's
// column sums). A 6 x 16 tile: 12 ymm accumulators, 2 for B, 1 broadcast A (of 16),
// run over the two halves of each panel.
#include "kernels/x86/avx2_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kMrI8 = 6;

}  // namespace

const IsaKernels& avx2_vnni_kernels() {
    static const IsaKernels k = with_i8_tile<Avx2, Vnni256, kMrI8, 2>(
        avx2_kernels(), Isa::avx2_vnni, I8Rows::u8);
    return k;
}

}  // namespace nemo::kernels::detail
