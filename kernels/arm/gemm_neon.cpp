// AArch64 Advanced SIMD kernels: a 5 x 16 register tile run over the two 16-wide halves
// of each 32-wide panel. Tested under qemu (scripts/test --aarch64); not timed on hardware.
//
// The tile, for Cortex-A76/A78 and Neoverse N1 (2 128-bit FMA pipes, 4-cycle FMA latency,
// 2 loads a cycle) and V1 (4 FMA pipes, 3 loads), all with 32 q registers:
// - 16 columns = 4 q registers of B per k step, half a panel: a panel is two slices and
//   never a masked remainder. A full 32-wide row needs 8 B registers, leaving room for
//   2 rows only, which loads twice the bytes per FMA.
// - 5 rows: 20 accumulators + 4 B + 5 A broadcasts (A is read in place, one scalar per
//   row) = 29 registers. 6 rows would need 24 + 4 + 6 = 34: GCC then keeps an accumulator
//   on the stack, a store and a reload in every k step. 20 independent FMA chains cover
//   the 8 (A76/N1) or 16 (V1) FMAs in flight that the pipes need.
// - Each k step: 20 FMAs against 9 loads, 10 cycles of FMA on A76/N1 (5 on V1) against
//   4.5 (3) of loads: the FMA pipes stay the limit.
#include "kernels/arm/neon_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kMr = 5;

}  // namespace

const IsaKernels& neon_kernels() {
    static const IsaKernels k = simd_kernels<Neon, kMr, 4>(Isa::neon);
    return k;
}

}  // namespace nemo::kernels::detail
