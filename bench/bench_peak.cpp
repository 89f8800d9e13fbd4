// BM_PeakFma: fp32 FMA throughput of the active ISA on all engine threads, the yardstick
// for every other benchmark's peak_fraction (see bench/peak.hpp); BM_PeakBf16: the same
// for bf16 dot products (the bf16 benchmarks' yardstick); BM_PeakI8: for the 8-bit products
// of the active ISA's int8 tile (int8 ops, 2 per multiply-add).
#include <omp.h>

#include <algorithm>
#include <ctime>
#include <mutex>

#include "bench/peak.hpp"
#include "bench/peak_probe.hpp"
#include "core/timer.hpp"
#include "kernels/dispatch.hpp"

namespace nemo::bench {
namespace {

using kernels::Isa;
using kernels::Precision;

// Plain loops the compiler vectorises at the baseline width (no ISA flags needed).
double fma_probe_generic(int64_t rounds, float* sink) {
    constexpr int kLanes = 64;
    float acc[kLanes];
    for (int i = 0; i < kLanes; ++i) acc[i] = float(i) * 1e-3f;
    for (int64_t r = 0; r < rounds; ++r) {
#pragma omp simd
        for (int i = 0; i < kLanes; ++i) acc[i] = acc[i] * 0.999999f + 1e-7f;
    }
    float sum = 0;
    for (float a : acc) sum += a;
    *sink = sum;
    return 2.0 * kLanes * double(rounds);
}

// The generic int8 tile's arithmetic: int32 multiply-adds at the baseline width.
double i8_probe_generic(int64_t rounds, float* sink) {
    constexpr int kLanes = 64;
    int32_t acc[kLanes];
    for (int i = 0; i < kLanes; ++i) acc[i] = i;
    for (int64_t r = 0; r < rounds; ++r) {
#pragma omp simd
        for (int i = 0; i < kLanes; ++i) acc[i] = acc[i] * 3 + 1;
    }
    int32_t sum = 0;
    for (int32_t a : acc) sum += a;
    *sink = float(sum);
    return 2.0 * kLanes * double(rounds);
}

using Probe = double (*)(int64_t rounds, float* sink);

// The probe of the ISA whose kernels run (the CPU's best, or NEMO_ISA's): its widest f32
// FMAs, for bf16 its bf16 dot products (f32 FMAs where it has none), for int8 the
// instructions of its int8 tile.
Probe probe_for(Isa isa, Precision p) {
    const bool i8 = p == Precision::int8;
    switch (isa) {
#if NEMO_X86
        case Isa::avx2: return i8 ? i8_probe_avx2 : fma_probe_avx2;
        case Isa::avx2_vnni: return i8 ? i8_probe_avxvnni : fma_probe_avx2;
        case Isa::avx512: return i8 ? i8_probe_avx512 : fma_probe_avx512;
        case Isa::avx512_vnni: return i8 ? i8_probe_avx512vnni : fma_probe_avx512;
        case Isa::avx512_bf16:
            return i8 ? i8_probe_avx512vnni
                      : p == Precision::bf16 ? bf16_probe_avx512bf16 : fma_probe_avx512;
#endif
#if NEMO_ARM
        case Isa::neon: return i8 ? i8_probe_generic : fma_probe_neon;  // generic int8 tile
        case Isa::neon_dotprod: return i8 ? i8_probe_neondot : fma_probe_neon;
#endif
        default: return i8 ? i8_probe_generic : fma_probe_generic;
    }
}

// Every thread runs `rounds` rounds; returns the total flops.
double fma_all_threads(int64_t rounds, Precision p) {
    const Probe probe = probe_for(kernels::active_isa(), p);
    double flops = 0;
#pragma omp parallel reduction(+ : flops)
    {
        float sink = 0;
        flops += probe(rounds, &sink);
        benchmark::DoNotOptimize(sink);
    }
    return flops;
}

constexpr int64_t kRounds = 1 << 20;

void peak_bench(benchmark::State& state, Precision p) {
    double flops = 0;
    const double cpu0 = process_cpu_time();
    for (auto _ : state) flops = fma_all_threads(kRounds, p);
    const double cpu = (process_cpu_time() - cpu0) / engine_threads();
    state.counters["GFLOPS"] =
        benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    state.counters["GFLOPS_cpu"] = flops * 1e-9 * double(state.iterations()) / cpu;
    state.counters["threads"] = engine_threads();
}
void BM_PeakFma(benchmark::State& state) { peak_bench(state, Precision::f32); }
void BM_PeakBf16(benchmark::State& state) { peak_bench(state, Precision::bf16); }
// GFLOPS here counts int8 ops (GOPS).
void BM_PeakI8(benchmark::State& state) { peak_bench(state, Precision::int8); }
BENCHMARK(BM_PeakFma)->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PeakBf16)->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PeakI8)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace

double process_cpu_time() {
    timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

int engine_threads() { return omp_get_max_threads(); }

namespace {

// Best of 3 probes after a warm-up (threads and clocks), once per precision and clock:
// flops per wall second, or per CPU second per thread.
double measured_peak(Precision p, bool cpu_time) {
    static double peak[3][2] = {};
    static std::once_flag once[3][2];
    const int i = int(p), j = cpu_time;
    std::call_once(once[i][j], [&] {
        fma_all_threads(kRounds / 4, p);
        for (int r = 0; r < 3; ++r) {
            const double cpu0 = process_cpu_time();
            Stopwatch w;
            // The CPU clock of the other threads advances at scheduler ticks: a probe of
            // a few ms reads about half their time, so it runs 32x longer.
            const double flops = fma_all_threads(cpu_time ? 32 * kRounds : kRounds, p);
            const double secs = cpu_time ? (process_cpu_time() - cpu0) / engine_threads() : w.seconds();
            peak[i][j] = std::max(peak[i][j], flops * 1e-9 / secs);
        }
    });
    return peak[i][j];
}

}  // namespace

double peak_gflops_cpu_time(Precision p) { return measured_peak(p, true); }
double peak_gflops(Precision p) { return measured_peak(p, false); }

}  // namespace nemo::bench
