#pragma once
// The peak probes behind BM_PeakFma and BM_PeakBf16 (bench_peak.cpp), one per ISA, each in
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
#endif
#if NEMO_ARM
double fma_probe_neon(int64_t rounds, float* sink);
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

}  // namespace
}  // namespace nemo::bench
