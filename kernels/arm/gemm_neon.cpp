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
#include <arm_neon.h>

#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

struct Neon {
    using reg = float32x4_t;
    static constexpr int W = 4;
    static reg zero() { return vdupq_n_f32(0.0f); }
    static reg set1(float x) { return vdupq_n_f32(x); }
    static reg load(const float* p) { return vld1q_f32(p); }
    static void store(float* p, reg v) { vst1q_f32(p, v); }
    // No masked loads: partial vectors go through a small buffer.
    static reg load_n(const float* p, int n) {
        if (n >= W) return vld1q_f32(p);
        float t[W] = {};
        for (int i = 0; i < n; ++i) t[i] = p[i];
        return vld1q_f32(t);
    }
    static void store_n(float* p, reg v, int n) {
        if (n >= W) return vst1q_f32(p, v);
        float t[W];
        vst1q_f32(t, v);
        for (int i = 0; i < n; ++i) p[i] = t[i];
    }
    static reg add(reg a, reg b) { return vaddq_f32(a, b); }
    static reg sub(reg a, reg b) { return vsubq_f32(a, b); }
    static reg mul(reg a, reg b) { return vmulq_f32(a, b); }
    static reg div(reg a, reg b) { return vdivq_f32(a, b); }
    static reg fmadd(reg a, reg b, reg c) { return vfmaq_f32(c, a, b); }
    static reg fmsub(reg a, reg b, reg c) { return vnegq_f32(vfmsq_f32(c, a, b)); }
    static reg fnmadd(reg a, reg b, reg c) { return vfmsq_f32(c, a, b); }
    static reg min(reg a, reg b) { return vminq_f32(a, b); }  // NaN-propagating
    static reg max(reg a, reg b) { return vmaxq_f32(a, b); }
    static reg abs(reg a) { return vabsq_f32(a); }
    static reg round(reg a) { return vrndnq_f32(a); }
    // a * 2^n for integral n in the normal range.
    static reg scale_pow2(reg a, reg n) {
        const int32x4_t e = vshlq_n_s32(vcvtq_s32_f32(n), 23);
        return vreinterpretq_f32_s32(vaddq_s32(vreinterpretq_s32_f32(a), e));
    }
    static reg copysign(reg mag, reg sign) {
        return vbslq_f32(vdupq_n_u32(0x80000000u), sign, mag);
    }
    // The even / odd k of W bf16 pairs (a bf16 panel row), widened exactly.
    static reg bf16_even(const uint16_t* p) {
        return vreinterpretq_f32_u32(vshlq_n_u32(vreinterpretq_u32_u16(vld1q_u16(p)), 16));
    }
    static reg bf16_odd(const uint16_t* p) {
        return vreinterpretq_f32_u32(
            vandq_u32(vreinterpretq_u32_u16(vld1q_u16(p)), vdupq_n_u32(0xffff0000u)));
    }
    // a < b ? x : y
    static reg select_lt(reg a, reg b, reg x, reg y) { return vbslq_f32(vcltq_f32(a, b), x, y); }
};

constexpr int kMr = 5;

}  // namespace

const IsaKernels& neon_kernels() {
    static const IsaKernels k{Isa::neon, kMr, tile<Neon, kMr, 4>, nullptr, nullptr, erf_n<Neon>,
                              softmax_cols<Neon>, softmax_rows<Neon>, winograd_in<Neon>,
                              winograd_out<Neon>, weighted_sums<Neon>, fma_peak<Neon>, nullptr};
    return k;
}

}  // namespace nemo::kernels::detail
