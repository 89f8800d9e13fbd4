// Armv8.2 dot-product kernels (compiled with +dotprod; chosen when the CPU reports
// HWCAP_ASIMDDP): the NEON table with int8 products by SDOT (per int32 lane, the dot
// product of 4 signed by 4 signed bytes added to the lane), so A is read as int8
// (I8Rows::s8) and needs no offset. A 6 x 16 tile: 24 q accumulators, 4 for B (4 columns
// x one k group of 4 each), 1 broadcast A group (of 32), run over the two halves of each
// panel. Tested under qemu (scripts/test --aarch64); not timed on hardware.
#include "kernels/arm/neon_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kMrI8 = 6;

}  // namespace

const IsaKernels& neon_dotprod_kernels() {
    static const IsaKernels k = with_i8_tile<Neon, DotNeon, kMrI8, 4>(
        neon_kernels(), Isa::neon_dotprod, I8Rows::s8);
    return k;
}

}  // namespace nemo::kernels::detail
