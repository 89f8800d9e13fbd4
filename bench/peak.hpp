#pragma once
// Shared by the benchmarks: the machine's measured fp32 FMA peak, so each benchmark can
// report its GFLOPS counter as a fraction of it.
#include <benchmark/benchmark.h>

#include <chrono>

namespace nemo::bench {

// Peak GFLOP/s of the active ISA with the engine's thread count, measured once (~0.1 s).
double peak_gflops();

// Runs fn() in the benchmark loop and sets the GFLOPS (rate) and peak_fraction counters
// for `flops` per iteration. Register with ->UseRealTime(): the work is multi-threaded.
template <class Fn>
void run_flops(benchmark::State& state, double flops, Fn&& fn) {
    const double peak = peak_gflops();
    const auto start = std::chrono::steady_clock::now();
    for (auto _ : state) fn();
    const double secs =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    state.counters["GFLOPS"] =
        benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    state.counters["peak_fraction"] = flops * 1e-9 * double(state.iterations()) / secs / peak;
}

}  // namespace nemo::bench
