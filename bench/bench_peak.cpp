// BM_PeakFma: fp32 FMA throughput of the active ISA on all engine threads, the yardstick
// for every other benchmark's peak_fraction.
#include <omp.h>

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
    for (auto _ : state) flops = fma_all_threads(kRounds);
    state.counters["GFLOPS"] =
        benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    state.counters["threads"] = omp_get_max_threads();
}
BENCHMARK(BM_PeakFma)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace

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
