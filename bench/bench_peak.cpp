// BM_PeakFma: fp32 FMA throughput of the active ISA on all engine threads, the yardstick
// for every other benchmark's peak_fraction (see bench/peak.hpp).
#include <omp.h>

#include <ctime>

#include "bench/peak.hpp"
#include "core/timer.hpp"
#include "kernels/microkernels.hpp"

namespace nemo::bench {
namespace {

// Every thread runs `rounds` rounds; returns the total flops.
double fma_all_threads(int64_t rounds) {
    const auto& k = kernels::detail::active_kernels();
    double flops = 0;
#pragma omp parallel reduction(+ : flops)
    {
        float sink = 0;
        flops += k.fma_peak(rounds, &sink);
        benchmark::DoNotOptimize(sink);
    }
    return flops;
}

constexpr int64_t kRounds = 1 << 20;

void BM_PeakFma(benchmark::State& state) {
    double flops = 0;
    const double cpu0 = process_cpu_time();
    for (auto _ : state) flops = fma_all_threads(kRounds);
    const double cpu = (process_cpu_time() - cpu0) / engine_threads();
    state.counters["GFLOPS"] =
        benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    state.counters["GFLOPS_cpu"] = flops * 1e-9 * double(state.iterations()) / cpu;
    state.counters["threads"] = engine_threads();
}
BENCHMARK(BM_PeakFma)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace

double process_cpu_time() {
    timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

int engine_threads() { return omp_get_max_threads(); }

double peak_gflops_cpu_time() {
    static const double peak = [] {
        fma_all_threads(kRounds / 4);
        double best = 0;
        for (int i = 0; i < 3; ++i) {
            const double cpu0 = process_cpu_time();
            const double flops = fma_all_threads(kRounds);
            const double cpu = (process_cpu_time() - cpu0) / engine_threads();
            best = std::max(best, flops * 1e-9 / cpu);
        }
        return best;
    }();
    return peak;
}

double peak_gflops() {
    static const double peak = [] {
        fma_all_threads(kRounds / 4);  // warm up the threads and clocks
        double best = 0;
        for (int i = 0; i < 3; ++i) {
            Stopwatch w;
            const double flops = fma_all_threads(kRounds);
            best = std::max(best, flops * 1e-9 / w.seconds());
        }
        return best;
    }();
    return peak;
}

}  // namespace nemo::bench
