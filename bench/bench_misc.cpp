// Memory-bound kernels: LayerNorm, GELU, bilinear x2 upsampling. Each reports
// bytes_per_second (floats read + written once) and GFLOPS counting the formula's
// arithmetic per element: LayerNorm 8 (sum, centred square-sum, normalise, scale, shift),
// GELU 5 (erf counted as one), bilinear 6 per output value (two 2-tap passes).
#include <random>
#include <vector>

#include "bench/peak.hpp"
#include "kernels/activations.hpp"
#include "kernels/norm.hpp"
#include "kernels/resample.hpp"

namespace nemo::bench {
namespace {

std::vector<float> random_vec(size_t n) {
    std::mt19937 rng(4);
    std::normal_distribution<float> d;
    std::vector<float> v(n);
    for (float& x : v) x = d(rng);
    return v;
}

void set_bytes(benchmark::State& state, double bytes) {
    state.counters["bytes_per_second"] =
        benchmark::Counter(bytes, benchmark::Counter::kIsIterationInvariantRate);
}

// Args: rows, cols.
void BM_LayerNorm(benchmark::State& state) {
    const int64_t rows = state.range(0), cols = state.range(1);
    const auto x = random_vec(size_t(rows * cols)), g = random_vec(size_t(cols)),
               b = random_vec(size_t(cols));
    std::vector<float> y(x.size());
    run_flops(state, 8.0 * double(rows * cols), [&] {
        kernels::layernorm(x.data(), cols, rows, cols, g.data(), b.data(), 1e-6f, y.data(), cols);
        benchmark::DoNotOptimize(y.data());
    });
    set_bytes(state, 8.0 * double(rows * cols));
}
BENCHMARK(BM_LayerNorm)->Args({1500, 768})->Args({256, 768})->UseRealTime();

// Arg: element count.
void BM_Gelu(benchmark::State& state) {
    const int64_t n = state.range(0);
    const auto x = random_vec(size_t(n));
    std::vector<float> y(x.size());
    run_flops(state, 5.0 * double(n), [&] {
        kernels::gelu(x.data(), y.data(), n);
        benchmark::DoNotOptimize(y.data());
    });
    set_bytes(state, 8.0 * double(n));
}
BENCHMARK(BM_Gelu)->Arg(1500 * 3072)->Arg(256 * 3072)->UseRealTime();

// Args: h, w, c (input); output 2h x 2w.
void BM_UpsampleBilinear(benchmark::State& state) {
    const int64_t h = state.range(0), w = state.range(1), c = state.range(2);
    const auto x = random_vec(size_t(h * w * c));
    std::vector<float> y(size_t(4 * h * w * c));
    run_flops(state, 6.0 * double(y.size()), [&] {
        kernels::upsample_bilinear2x_align_corners(x.data(), h, w, c, y.data());
        benchmark::DoNotOptimize(y.data());
    });
    set_bytes(state, 4.0 * double(x.size() + y.size()));
}
BENCHMARK(BM_UpsampleBilinear)->Args({64, 64, 256})->Args({128, 128, 128})->UseRealTime();

}  // namespace
}  // namespace nemo::bench
