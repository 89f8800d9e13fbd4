#pragma once
// The peak probes behind BM_PeakFma, BM_PeakBf16 and BM_PeakI8 (bench_peak.cpp), one per ISA, each in
// a file compiled with its ISA's flags as the kernels are (bench/x86/, bench/arm/; see
// CMakeLists.txt). A probe runs `rounds` rounds of independent register-resident
// multiply-adds and returns the flops done, with a sum through *sink so that the work
// cannot be optimised away. The ISA files include only this header, intrinsics and a
// vector-ops header of kernels/: an inline function of a wider header compiled there with
// AVX-512 flags could be the copy the linker keeps for every caller.
#include <cstdint>

namespace nemo::bench {

#if NEMO_X86
double fma_probe_avx2(int64_t rounds, float* sink);
double fma_probe_avx512(int64_t rounds, float* sink);
// vdpbf16ps: 2 flops per bf16 pair and lane.
double bf16_probe_avx512bf16(int64_t rounds, float* sink);
// The 8-bit products of the int8 tiles, 2 ops per multiply-add: vpmaddwd + vpaddd (int16
// pairs into int32, the AVX2 and AVX-512 tiles without VNNI), vpdpbusd ymm / zmm.
double i8_probe_avx2(int64_t rounds, float* sink);
double i8_probe_avx512(int64_t rounds, float* sink);
double i8_probe_avxvnni(int64_t rounds, float* sink);
double i8_probe_avx512vnni(int64_t rounds, float* sink);
#endif
#if NEMO_ARM
double fma_probe_neon(int64_t rounds, float* sink);
double i8_probe_neondot(int64_t rounds, float* sink);  // SDOT
#endif

namespace {

// FMAs over a vector-ops struct V of kernels/ (Avx2, Avx512, Neon): 12 independent
// accumulators cover FMA latency x throughput of current x86 cores and leave registers
// for the operands even with AVX2's 16. Internal linkage, as the kernels.
template <class V>
double fma_chains(int64_t rounds, float* sink) {
    using R = typename V::reg;
    constexpr int kChains = 12;
    R acc[kChains];
    for (int i = 0; i < kChains; ++i) acc[i] = V::set1(float(i) * 1e-3f);
    const R x = V::set1(0.999999f), y = V::set1(1e-7f);
    for (int64_t r = 0; r < rounds; ++r) {
#pragma GCC unroll 16
        for (int i = 0; i < kChains; ++i) acc[i] = V::fmadd(acc[i], x, y);
    }
    R sum = V::zero();
    for (int i = 0; i < kChains; ++i) sum = V::add(sum, acc[i]);
    float lanes[V::W];
    V::store(lanes, sum);
    *sink = lanes[0];
    return 2.0 * kChains * V::W * double(rounds);
}

// Integer multiply-adds over an int8 ops struct I of kernels/ (tile_i8_m's: zero, dot),
// Chains independent accumulators, acc[i] = I::dot(acc[i], x[i], y). An accumulating dot
// (vpdpbusd, SDOT) cannot be hoisted out of the loop, so touch may do nothing; where dot
// is a product then an add (vpmaddwd + vpaddd), touch hides x[i] from the optimiser each
// round (an empty asm on a copy it returns), so the products are computed every round as in the tile, and the
// chains are only as long as the add's latency. Returns 2 ops per multiply-add, `macs` of
// them per I::dot.
template <class I, int Chains, class Touch>
double dot_chains(int64_t rounds, float* sink, typename I::acc x0, typename I::acc y, int macs,
                  Touch touch) {
    using A = typename I::acc;
    A acc[Chains], x[Chains];
    for (int i = 0; i < Chains; ++i) acc[i] = I::zero(), x[i] = x0;
    for (int64_t r = 0; r < rounds; ++r) {
#pragma GCC unroll 16
        for (int i = 0; i < Chains; ++i) x[i] = touch(x[i]);
#pragma GCC unroll 16
        for (int i = 0; i < Chains; ++i) acc[i] = I::dot(acc[i], x[i], y);
    }
    int32_t sum = 0;
#pragma GCC unroll 16
    for (int i = 0; i < Chains; ++i) {  // unrolled, or acc is kept in memory in the loop
        const A v = acc[i];
        int32_t lane;
        __builtin_memcpy(&lane, &v, 4);
        sum += lane;
    }
    *sink = float(sum);
    return 2.0 * Chains * macs * double(rounds);
}

// touch for accumulating dot products.
struct Keep {
    template <class T>
    T operator()(T v) const { return v; }
};

}  // namespace
}  // namespace nemo::bench
