// BM_Gemm/M/K/N: linear() with packed weights and bias, Y[M, N] = X[M, K] W[N, K]^T + b,
// at the model's shapes (ViT-B MLP/QKV on 256 and 1500 tokens, 512-wide decoder MLP).
#include <random>
#include <vector>

#include "bench/peak.hpp"
#include "kernels/gemm.hpp"

namespace nemo::bench {
namespace {

std::vector<float> random_vec(size_t n) {
    std::mt19937 rng(1);
    std::uniform_real_distribution<float> d(-1.0f, 1.0f);
    std::vector<float> v(n);
    for (float& x : v) x = d(rng);
    return v;
}

void gemm_bench(benchmark::State& state, kernels::Precision p) {
    const int64_t m = state.range(0), k = state.range(1), n = state.range(2);
    const auto x = random_vec(size_t(m * k)), w = random_vec(size_t(n * k)),
               b = random_vec(size_t(n));
    std::vector<float> y(size_t(m * n));
    const auto pw = kernels::PackedWeights::pack(w.data(), n, k, p);
    run_flops(
        state, 2.0 * double(m) * double(n) * double(k),
        [&] {
            kernels::linear(x.data(), m, k, pw, b.data(), y.data(), n);
            benchmark::DoNotOptimize(y.data());
        },
        p);
}
// BM_GemmBf16: the same with Precision::bf16 (bf16 panels; fraction of the bf16 peak);
// BM_GemmI8 with Precision::int8 (int8 panels, X quantized per row in the call; fraction
// of BM_PeakI8, GFLOPS counting int8 ops).
void BM_Gemm(benchmark::State& state) { gemm_bench(state, kernels::Precision::f32); }
void BM_GemmBf16(benchmark::State& state) { gemm_bench(state, kernels::Precision::bf16); }
void BM_GemmI8(benchmark::State& state) { gemm_bench(state, kernels::Precision::int8); }
void gemm_shapes(benchmark::internal::Benchmark* b) {
    b->Args({256, 768, 3072})
        ->Args({256, 3072, 768})
        ->Args({256, 768, 768})
        ->Args({256, 768, 2304})
        ->Args({1500, 768, 2304})
        ->Args({1500, 768, 3072})
        ->Args({1500, 512, 512})
        ->Args({1500, 512, 2048})
        // The vitb14 DPT head's fused products at 224 px: act_1's conv + ConvTranspose +
        // 3x3 (FusedUpConv3x3), head.0 and head.2 with their upsample (UpsampleConv3x3).
        ->Args({256, 768, 9216})
        ->Args({4096, 256, 1152})
        ->Args({16384, 128, 288})
        ->UseRealTime()
        ->Unit(benchmark::kMillisecond);
}
BENCHMARK(BM_Gemm)->Apply(gemm_shapes);
BENCHMARK(BM_GemmBf16)->Apply(gemm_shapes);
// The ViT-B backbone's products at 518 px (37 x 37 = 1369 tokens: QKV, projection, MLP)
// first, then the shapes above.
void gemm_i8_shapes(benchmark::internal::Benchmark* b) {
    b->Args({1369, 768, 2304})->Args({1369, 768, 768})->Args({1369, 768, 3072})->Args({1369, 3072, 768});
    gemm_shapes(b);
}
BENCHMARK(BM_GemmI8)->Apply(gemm_i8_shapes);

// gemm() packs B on every call (the backward passes' path).
void BM_GemmUnpacked(benchmark::State& state) {
    const int64_t m = state.range(0), k = state.range(1), n = state.range(2);
    const auto a = random_vec(size_t(m * k)), b = random_vec(size_t(k * n));
    std::vector<float> c(size_t(m * n));
    run_flops(state, 2.0 * double(m) * double(n) * double(k), [&] {
        kernels::gemm(false, false, m, n, k, 1.0f, a.data(), k, b.data(), n, 0.0f, c.data(), n);
        benchmark::DoNotOptimize(c.data());
    });
}
BENCHMARK(BM_GemmUnpacked)->Args({1500, 768, 768})->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace nemo::bench
