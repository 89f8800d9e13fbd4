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

struct DotNeon {
    using acc = int32x4_t;
    static constexpr int C = 4, P = 1, bytes = 1;
    static acc zero() { return vdupq_n_s32(0); }
    static acc load_b(const int8_t* p) { return vreinterpretq_s32_s8(vld1q_s8(p)); }
    static acc bcast_a(const uint8_t* p) {
        int32_t v;
        __builtin_memcpy(&v, p, 4);
        return vdupq_n_s32(v);
    }
    static acc dot(acc c, acc a, acc b) {
        return vdotq_s32(c, vreinterpretq_s8_s32(a), vreinterpretq_s8_s32(b));
    }
    static float32x4_t sums(const acc* a, const int32_t*, int, int) { return vcvtq_f32_s32(a[0]); }
};

}  // namespace

const IsaKernels& neon_dotprod_kernels() {
    static const IsaKernels k = [] {
        IsaKernels t = neon_kernels();
        t.isa = Isa::neon_dotprod;
        t.mr_i8 = kMrI8;
        t.i8_rows = I8Rows::s8;
        t.tile_i8 = tile_i8<Neon, DotNeon, kMrI8, 4>;
        return t;
    }();
    return k;
}

}  // namespace nemo::kernels::detail
