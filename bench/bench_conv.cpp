// Convolutions at the DPT head's and the patch embedding's shapes (NHWC, one image), by the
// algorithm PackedConv picks (Winograd for the 3x3 / stride 1 ones). GFLOPS counts the
// flops executed (PackedConv::flops: 2 ho wo cout (kh kw cin) for im2col + GEMM), 2 h w cin
// (k k cout) for the transposed convolution.
#include <random>
#include <vector>

#include "bench/peak.hpp"
#include "kernels/conv.hpp"

namespace nemo::bench {
namespace {

std::vector<float> random_vec(size_t n) {
    std::mt19937 rng(3);
    std::uniform_real_distribution<float> d(-1.0f, 1.0f);
    std::vector<float> v(n);
    for (float& x : v) x = d(rng);
    return v;
}

void conv_bench(benchmark::State& state, int64_t h, int64_t w, int64_t cin, int64_t cout, int k,
                int stride, int pad, kernels::Precision p = kernels::Precision::f32,
                kernels::Epilogue act = kernels::Epilogue::none) {
    const auto x = random_vec(size_t(h * w * cin));
    const auto wt = random_vec(size_t(cout * cin * k * k)), b = random_vec(size_t(cout));
    const auto conv =
        kernels::PackedConv::pack(wt.data(), b.data(), cout, cin, k, k, {stride, pad, act}, p);
    std::vector<float> y(size_t(conv.out_h(h) * conv.out_w(w) * cout));
    run_flops(
        state, conv.flops(1, h, w),
        [&] {
            kernels::conv2d(x.data(), 1, h, w, conv, y.data());
            benchmark::DoNotOptimize(y.data());
        },
        p);
}

// Args: h, w, cin, cout.
void BM_Conv3x3(benchmark::State& state) {
    conv_bench(state, state.range(0), state.range(1), state.range(2), state.range(3), 3, 1, 1);
}
// The same 3x3 by im2col + GEMM, against BM_Conv3x3's Winograd: a LeakyReLU epilogue is one
// Winograd's output loop does not apply, so PackedConv packs it for im2col (the epilogue's
// cost, one pass over the output in the GEMM's store, is small beside the GEMM). GFLOPS
// counts what each executes: compare the times.
void BM_Conv3x3Im2col(benchmark::State& state) {
    conv_bench(state, state.range(0), state.range(1), state.range(2), state.range(3), 3, 1, 1,
               kernels::Precision::f32, kernels::Epilogue::leaky_relu);
}
// Precision::bf16 (fraction of the bf16 peak).
void BM_Conv3x3Bf16(benchmark::State& state) {
    conv_bench(state, state.range(0), state.range(1), state.range(2), state.range(3), 3, 1, 1,
               kernels::Precision::bf16);
}
void BM_Conv3x3s2(benchmark::State& state) {
    conv_bench(state, state.range(0), state.range(1), state.range(2), state.range(3), 3, 2, 1);
}
void BM_Conv1x1(benchmark::State& state) {
    conv_bench(state, state.range(0), state.range(1), state.range(2), state.range(3), 1, 1, 0);
}
// Arg: image side; 14x14 stride 14, 3 -> 768 (DINOv2 ViT-B/14).
void BM_PatchEmbed(benchmark::State& state) {
    conv_bench(state, state.range(0), state.range(0), 3, 768, 14, 14, 0);
}

// Args: h, w, channels (cin == cout); kernel == stride == K.
template <int K>
void BM_ConvTranspose(benchmark::State& state) {
    const int64_t h = state.range(0), w = state.range(1), c = state.range(2);
    const auto x = random_vec(size_t(h * w * c));
    const auto wt = random_vec(size_t(c * c * K * K)), b = random_vec(size_t(c));
    const auto conv = kernels::PackedConvTranspose::pack(wt.data(), b.data(), c, c, K);
    std::vector<float> y(size_t(h * w * K * K * c));
    run_flops(state, 2.0 * double(h * w * c) * double(K * K * c), [&] {
        kernels::conv_transpose(x.data(), 1, h, w, conv, y.data());
        benchmark::DoNotOptimize(y.data());
    });
}
void BM_ConvTranspose4(benchmark::State& state) { BM_ConvTranspose<4>(state); }
void BM_ConvTranspose2(benchmark::State& state) { BM_ConvTranspose<2>(state); }

BENCHMARK(BM_Conv3x3)
    ->Args({64, 64, 768, 256})
    ->Args({64, 64, 256, 256})
    ->Args({128, 128, 256, 256})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Conv3x3Im2col)
    ->Args({64, 64, 768, 256})
    ->Args({64, 64, 256, 256})
    ->Args({128, 128, 256, 256})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Conv3x3Bf16)
    ->Args({64, 64, 768, 256})
    ->Args({64, 64, 256, 256})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Conv3x3s2)->Args({16, 16, 768, 768})->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Conv1x1)->Args({64, 64, 768, 768})->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ConvTranspose4)->Args({16, 16, 768})->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ConvTranspose2)->Args({16, 16, 768})->UseRealTime()->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PatchEmbed)->Arg(224)->UseRealTime()->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace nemo::bench
