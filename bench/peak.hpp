#pragma once
// Shared by the benchmarks: the machine's measured fp32 FMA peak, so each benchmark can
// report its rate as a fraction of it.
//
// Two views of every rate: GFLOPS / peak_fraction over wall-clock time (the real speed
// on an idle machine), and GFLOPS_cpu / peak_fraction_cpu over the process CPU time per
// thread, which on a loaded machine (2 cores shared by many builds) still estimates the
// idle-machine rate, conservatively, since OpenMP spin-waiting counts as CPU time.
#include <benchmark/benchmark.h>

#include <chrono>

#include "kernels/gemm.hpp"

namespace nemo::bench {

// Peak GFLOP/s of the active ISA on all engine threads, wall clock, measured once per
// precision: f32 FMAs, or bf16 dot products (f32 FMAs where the ISA has none, since bf16
// products then run as f32 arithmetic), or for int8 the 8-bit products of its int8 tile
// (GOPS, 2 ops per multiply-add).
double peak_gflops(kernels::Precision p = kernels::Precision::f32);
// The same probe per CPU-second per thread, times the thread count; measured once.
double peak_gflops_cpu_time(kernels::Precision p = kernels::Precision::f32);
// Seconds of CPU time used by this process so far (all threads).
double process_cpu_time();
int engine_threads();

// Runs fn() in the benchmark loop and sets GFLOPS (rate counter), peak_fraction,
// GFLOPS_cpu and peak_fraction_cpu for `flops` per iteration, against the peak of
// precision p. Register with ->UseRealTime(): the work is multi-threaded.
template <class Fn>
void run_flops(benchmark::State& state, double flops, Fn&& fn,
               kernels::Precision p = kernels::Precision::f32) {
    const double peak = peak_gflops(p), peak_cpu = peak_gflops_cpu_time(p);
    const double cpu0 = process_cpu_time();
    const auto start = std::chrono::steady_clock::now();
    for (auto _ : state) fn();
    const double secs =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    const double cpu = (process_cpu_time() - cpu0) / engine_threads();
    const double work = flops * 1e-9 * double(state.iterations());
    state.counters["GFLOPS"] =
        benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
    state.counters["peak_fraction"] = work / secs / peak;
    state.counters["GFLOPS_cpu"] = work / cpu;
    state.counters["peak_fraction_cpu"] = work / cpu / peak_cpu;
}

}  // namespace nemo::bench
