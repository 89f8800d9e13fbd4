// BM_Attention/Nq/Nk/heads/head_dim: attention() forward; FLOPs = 4 Nq Nk d heads
// (the two products; softmax not counted). BM_AttentionBf16: with Precision::bf16, as a
// fraction of the bf16 peak; BM_AttentionBf16PackedKV: the same with K/V packed once
// outside the timed call (kernels::PackedKV), as decode reads a NeMO's memory.
// BM_AttentionBackward/Nq/Nk/heads/head_dim/kv: attention_backward(), dQ, dK, dV when
// kv = 1 (self-attention), dQ only when kv = 0 (cross-attention). Counted FLOPs are the
// products at 2 Nq Nk d heads each: with kv the recomputed S, dP, dV, dK, dQ (5, i.e.
// 2.5x the forward), without kv S, dP, dQ (3); exp and the elementwise dS not counted.
#include <cmath>
#include <random>
#include <vector>

#include "bench/peak.hpp"
#include "kernels/attention.hpp"

namespace nemo::bench {
namespace {

std::vector<float> random_vec(size_t n) {
    std::mt19937 rng(2);
    std::uniform_real_distribution<float> d(-1.0f, 1.0f);
    std::vector<float> v(n);
    for (float& x : v) x = d(rng);
    return v;
}

// packed_kv: K/V rounded into a kernels::PackedKV once, before timing (bf16 only).
void attention_bench(benchmark::State& state, kernels::Precision p, bool packed_kv = false) {
    const int64_t nq = state.range(0), nk = state.range(1);
    const int heads = int(state.range(2)), d = int(state.range(3));
    const int64_t w = int64_t(heads) * d;
    const auto q = random_vec(size_t(nq * w)), k = random_vec(size_t(nk * w)),
               v = random_vec(size_t(nk * w));
    std::vector<float> o(size_t(nq * w)), lse(size_t(heads * nq));
    const float scale = 1.0f / std::sqrt(float(d));
    if (packed_kv && !kernels::bf16_dot_available())
        return state.SkipWithError("no bf16 dot products on this CPU");
    const kernels::PackedKV kv =
        packed_kv ? kernels::PackedKV::pack({k.data(), w}, {v.data(), w}, nk, heads, d)
                  : kernels::PackedKV();
    run_flops(
        state, 4.0 * double(nq) * double(nk) * double(w),
        [&] {
            if (packed_kv)
                kernels::attention({q.data(), w}, kv, nq, scale, {o.data(), w}, lse.data());
            else
                kernels::attention({q.data(), w}, {k.data(), w}, {v.data(), w}, nq, nk, heads, d,
                                   scale, {o.data(), w}, lse.data(), p);
            benchmark::DoNotOptimize(o.data());
        },
        p);
}
void BM_Attention(benchmark::State& state) { attention_bench(state, kernels::Precision::f32); }
void BM_AttentionBf16(benchmark::State& state) { attention_bench(state, kernels::Precision::bf16); }
void BM_AttentionBf16PackedKV(benchmark::State& state) {
    attention_bench(state, kernels::Precision::bf16, true);
}
void attention_shapes(benchmark::internal::Benchmark* b) {
    b->Args({256, 1500, 8, 96})
        ->Args({256, 256, 8, 96})
        ->Args({1500, 1024, 8, 96})
        ->Args({256, 1500, 12, 64})
        ->Args({1500, 1500, 12, 64})
        ->UseRealTime()
        ->Unit(benchmark::kMillisecond);
}
BENCHMARK(BM_Attention)->Apply(attention_shapes);
BENCHMARK(BM_AttentionBf16)->Apply(attention_shapes);
BENCHMARK(BM_AttentionBf16PackedKV)->Apply(attention_shapes);

void BM_AttentionBackward(benchmark::State& state) {
    const int64_t nq = state.range(0), nk = state.range(1);
    const int heads = int(state.range(2)), d = int(state.range(3));
    const bool kv = state.range(4) != 0;
    const int64_t w = int64_t(heads) * d;
    const auto q = random_vec(size_t(nq * w)), k = random_vec(size_t(nk * w)),
               v = random_vec(size_t(nk * w)), g = random_vec(size_t(nq * w));
    std::vector<float> o(size_t(nq * w)), lse(size_t(heads * nq)), dq(size_t(nq * w)),
        dk(size_t(nk * w)), dv(size_t(nk * w));
    const float scale = 1.0f / std::sqrt(float(d));
    kernels::attention({q.data(), w}, {k.data(), w}, {v.data(), w}, nq, nk, heads, d, scale,
                       {o.data(), w}, lse.data());
    run_flops(state, (kv ? 10.0 : 6.0) * double(nq) * double(nk) * double(w), [&] {
        kernels::attention_backward({q.data(), w}, {k.data(), w}, {v.data(), w}, {o.data(), w},
                                    lse.data(), {g.data(), w}, nq, nk, heads, d, scale,
                                    {dq.data(), w}, {kv ? dk.data() : nullptr, w},
                                    {kv ? dv.data() : nullptr, w});
        benchmark::DoNotOptimize(dq.data());
    });
}
BENCHMARK(BM_AttentionBackward)
    ->Args({1500, 1500, 8, 96, 1})  // encoder lifting self-attention VJP (vitb14)
    ->Args({1500, 1024, 8, 96, 0})  // lifting cross-attention VJP over 4 templates
    ->Args({1024, 256, 8, 96, 1})
    ->Args({256, 1500, 2, 64, 1})   // few heads: work items are key blocks too
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace nemo::bench
