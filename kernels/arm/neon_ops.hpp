#pragma once
// The Advanced SIMD vector operations of the kernels written once in
// kernels/x86/simd_kernels.hpp and the SDOT int8 ops struct (DotNeon, where compiled with
// +dotprod), for gemm_neon.cpp, gemm_neondot.cpp and the benchmarks' peak probes
// (bench/arm/peak_neon.cpp, peak_neondot.cpp); internal linkage, as the x86 ones.
#include <arm_neon.h>

#include <cstdint>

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
    // The first n of integral q in [-127, 255] as bytes (the low byte of each: int8 or
    // uint8), or q in the int16 range as int16.
    static void store_i8(uint8_t* p, reg q, int n) {
        const int16x4_t h = vmovn_s32(vcvtq_s32_f32(q));
        const uint8x8_t b = vreinterpret_u8_s8(vmovn_s16(vcombine_s16(h, h)));
        uint8_t t[8];
        vst1_u8(t, b);
        for (int i = 0; i < n && i < W; ++i) p[i] = t[i];
    }
    static void store_i16(int16_t* p, reg q, int n) {
        const int16x4_t h = vmovn_s32(vcvtq_s32_f32(q));
        if (n >= W) return vst1_s16(p, h);
        int16_t t[W];
        vst1_s16(t, h);
        for (int i = 0; i < n; ++i) p[i] = t[i];
    }
};

#if defined(__ARM_FEATURE_DOTPROD)
// int8 products by SDOT (kernels/arm/gemm_neondot.cpp): per int32 lane, the dot product of
// 4 signed by 4 signed bytes added to the lane, so A is read as int8 (I8Rows::s8) with no
// offset; 4 columns per accumulator.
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
#endif

}  // namespace
}  // namespace nemo::kernels::detail
