// BM_Model*: the whole model and its stages on a real weights file, for bench/compare
// (issue 9), which runs the same inputs through the PyTorch reference.
//
//   NEMO_BENCH_WEIGHTS  a weights file (e.g. make_golden.py --full's model.safetensors)
//   NEMO_BENCH_INPUTS   a safetensors file written by bench/compare: templates [T,S,S,3] and
//                       queries [Q,S,S,3] (preprocessed, channels last), sample_points [n,3],
//                       and one NeMO (nemo.<key> for the NeMO object's six tensors) that the
//                       decode benchmarks decode against
//   NEMO_BENCH_PRECISION f32 (default), bf16 or int8: the load option (LoadOptions::precision)
// Unset, every benchmark stops with SkipWithError. Each benchmark makes one untimed call
// first (first touch of the activation buffers, the position-table cache), then times
// one iteration per repetition (bench/compare alternates processes with PyTorch).
// Counters: GFLOP = floating-point operations one call executes (multiply-add = 2; the
// engine's own count, e.g. after the DPT head's exact folds), GFLOPS, peak_fraction.
#include <benchmark/benchmark.h>

#include <cstdlib>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "bench/peak.hpp"
#include "nets/dpt.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "weights/loader.hpp"

namespace nemo::bench {
namespace {

using nets::CrossLayer;
using nets::DecoderLayer;
using nets::Encoder;
using nets::Field;
using nets::MultiheadAttention;
using nets::SelfLayer;

// ---- FLOP counts of the encoder stages (multiply-add = 2) --------------------------------
// A Linear on `rows` rows: forward and its input-VJP cost the same.
double linear_flops(const nets::Linear& l, double rows) {
    return 2.0 * rows * double(l.in) * double(l.out);
}

double field_flops(const Field& f, double n) {
    double s = linear_flops(f.mlp.input_layer, n) + linear_flops(f.mlp.output_layer, n);
    for (const auto& h : f.mlp.hidden) s += linear_flops(h, n);
    return s;
}

// Attention of nq queries over nk keys: scores + mix forward; their VJP w.r.t. Q alone
// (constant memory) repeats both products, w.r.t. Q, K and V (self-attention) doubles it.
double attention_flops(double nq, double nk, double d) { return 4.0 * nq * nk * d; }

double ffn_flops(const nets::Linear& l1, const nets::Linear& l2, double n) {
    return linear_flops(l1, n) + linear_flops(l2, n);
}

// Self-attention block on n tokens; `vjp`: its input-VJP instead of the forward.
double self_attn_flops(const MultiheadAttention& a, double n, bool vjp) {
    return linear_flops(a.q_proj, n) + linear_flops(a.kv_proj, n) + linear_flops(a.out_proj, n) +
           attention_flops(n, n, double(a.d)) * (vjp ? 2.0 : 1.0);
}

// Cross-attention of nq queries to nk memory rows. The memory's K/V projection is part of
// the forward only (the memory is a constant for the VJP).
double cross_attn_flops(const MultiheadAttention& a, double nq, double nk, bool vjp) {
    return linear_flops(a.q_proj, nq) + (vjp ? 0.0 : linear_flops(a.kv_proj, nk)) +
           linear_flops(a.out_proj, nq) + attention_flops(nq, nk, double(a.d));
}

double layer_flops(const SelfLayer& l, double n, bool vjp) {
    return self_attn_flops(l.self_attn, n, vjp) + ffn_flops(l.linear1, l.linear2, n);
}
double layer_flops(const CrossLayer& l, double nq, double nk, bool vjp) {
    return cross_attn_flops(l.multihead_attn, nq, nk, vjp) + ffn_flops(l.linear1, l.linear2, nq);
}
double layer_flops(const DecoderLayer& l, double nq, double nk, bool vjp) {
    return self_attn_flops(l.self_attn, nq, vjp) + cross_attn_flops(l.multihead_attn, nq, nk, vjp) +
           ffn_flops(l.linear1, l.linear2, nq);
}

double cross_view_flops(const Encoder& e, double t, double gg) {
    double s = 0;
    for (size_t i = 0; i < e.cross_view_cross.size(); ++i) {
        if (t > 1) s += layer_flops(e.cross_view_cross[i], (t - 1) * gg, gg, false);
        s += layer_flops(e.cross_view_self[i], t * gg, false);
    }
    return s;
}

// Point encoder + lifting + UDF on n points over m memory rows; `vjp`: their input-VJPs.
double lift_pass_flops(const Encoder& e, double n, double m, bool vjp) {
    double s = field_flops(e.point_encoder, n) + field_flops(e.udf, n);
    for (const auto& l : e.lifting_decoder) s += layer_flops(l, n, m, vjp);
    for (const auto& l : e.lifting_cross) s += layer_flops(l, n, m, vjp);
    for (const auto& l : e.lifting_self) s += layer_flops(l, n, vjp);
    return s;
}

// The gradient stage: every VJP, plus the point encoder on the surface points.
double gradient_flops(const Encoder& e, double n, double m) {
    return lift_pass_flops(e, n, m, true) + field_flops(e.point_encoder, n);
}

// ---- the shared model and inputs, loaded once per process -------------------------------
struct Setup {
    Model model;
    std::optional<nets::DptHead> head;  // Model does not expose its head
    Tensor templates, queries, points;
    NemoObject nemo;
    nets::TokenDecoder::Memory memory;
    Tensor query_tokens;              // backbone output of query 0, [1, g*g, d]
    std::vector<Tensor> token_maps;   // token stack output of query 0
    Tensor cross_view;                // cross-view output of the first 4 templates
};

const char* env(const char* name) {
    const char* v = std::getenv(name);
    return v && *v ? v : nullptr;
}

constexpr int64_t kStageTemplates = 4;

// NEMO_BENCH_PRECISION as the load option.
LoadOptions bench_options() {
    LoadOptions options;
    if (const char* prec = env("NEMO_BENCH_PRECISION")) {
        const std::string p(prec);
        NEMO_CHECK(p == "f32" || p == "bf16" || p == "int8", "NEMO_BENCH_PRECISION=", p,
                   ": expected f32, bf16 or int8");
        options.precision = p == "int8"   ? kernels::Precision::int8
                            : p == "bf16" ? kernels::Precision::bf16
                                          : kernels::Precision::f32;
    }
    return options;
}

const Setup* setup(benchmark::State& state) {
    static const std::unique_ptr<Setup> s = []() -> std::unique_ptr<Setup> {
        const char* weights = env("NEMO_BENCH_WEIGHTS");
        const char* inputs = env("NEMO_BENCH_INPUTS");
        if (!weights || !inputs) return nullptr;
        const LoadOptions options = bench_options();
        auto p = std::make_unique<Setup>(Setup{Model::load(weights, options)});
        const auto file = weights::SafeTensorsFile::open(weights);
        weights::Loader loader(file, options.precision);
        p->head.emplace(
            nets::DptHead::load(loader, "dense_xyz_mapping.regression_head.", p->model.config()));
        const auto in = weights::SafeTensorsFile::open(inputs);
        p->templates = in.load("templates");
        p->queries = in.load("queries");
        p->points = in.load("sample_points");
        NemoObject& o = p->nemo;
        o.surface_points = in.load("nemo.surface_points");
        o.features_3d = in.load("nemo.features_3d");
        o.features_3d_updated = in.load("nemo.features_3d_updated");
        o.sample_points = in.load("nemo.sample_points");
        o.distances = in.load("nemo.distances");
        o.gradients = in.load("nemo.gradients");
        o.model_fingerprint = p->model.identity();
        o.num_templates = int(kStageTemplates);
        o.image_size = int(p->model.image_size());
        const auto& td = p->model.token_decoder();
        p->memory = td.project_memory(o.features_3d_updated);
        p->query_tokens = p->model.backbone().forward(p->queries.slice(0, 1));
        const nets::TokenDecoder::Memory* one[] = {&p->memory};
        p->token_maps = td.forward(p->query_tokens, one);
        p->cross_view = p->model.encoder().cross_view(
            p->model.backbone().forward(p->templates.slice(0, kStageTemplates)));
        return p;
    }();
    if (!s) state.SkipWithError("set NEMO_BENCH_WEIGHTS and NEMO_BENCH_INPUTS (bench/compare)");
    return s.get();
}

// One untimed call, then the timed loop with the FLOP counters.
template <class Fn>
void run(benchmark::State& state, double flops, Fn&& fn) {
    fn();
    run_flops(state, flops, fn);
    state.counters["GFLOP"] = flops * 1e-9;
}

bool enough(benchmark::State& state, const Tensor& t, int64_t need, const char* what) {
    if (t.size(0) >= need) return true;
    state.SkipWithError((std::string("NEMO_BENCH_INPUTS holds too few ") + what).c_str());
    return false;
}

void BM_ModelDecode(benchmark::State& state) {
    const Setup* s = setup(state);
    const int64_t q = state.range(0);
    if (!s || !enough(state, s->queries, q, "queries")) return;
    const Tensor queries = s->queries.slice(0, q);
    const NemoObject nemos[] = {s->nemo};
    const double flops = s->model.decode_flops(1, q, s->nemo.surface_points.size(0)).total();
    run(state, flops, [&] {
        auto maps = s->model.decode_preprocessed(nemos, queries);
        benchmark::DoNotOptimize(maps.pts3d.data());
    });
}

// One frame of a stream (nemo::Stream, `nemo track`): query 0 against K NeMOs whose K/V
// were projected before, as a stream keeps them across frames (no preprocessing).
// Counters backbone_ms, tokens_ms, head_ms: the split `nemo track` reports per frame.
void BM_StreamFrame(benchmark::State& state) {
    const Setup* s = setup(state);
    if (!s) return;
    const int64_t k = state.range(0);
    const Tensor query = s->queries.slice(0, 1);
    const std::vector<const Model::Memory*> memories(size_t(k), &s->memory);
    const std::vector<int64_t> query_of(size_t(k), 0);
    const auto f = s->model.decode_flops(k, 1, s->nemo.surface_points.size(0));
    Model::DecodeTimes sum;
    int64_t frames = -1;  // run()'s warm-up call is not counted
    run(state, f.total() - f.memory, [&] {
        Model::DecodeTimes t;
        auto maps = s->model.decode_preprocessed(query, memories, query_of, &t);
        benchmark::DoNotOptimize(maps.pts3d.data());
        if (frames++ < 0) return;
        sum.backbone += t.backbone;
        sum.tokens += t.tokens;
        sum.head += t.head;
    });
    const double per = frames > 0 ? 1e3 / double(frames) : 0;
    state.counters["backbone_ms"] = sum.backbone * per;
    state.counters["tokens_ms"] = sum.tokens * per;
    state.counters["head_ms"] = sum.head * per;
}

void BM_ModelEncode(benchmark::State& state) {
    const Setup* s = setup(state);
    const int64_t t = state.range(0);
    if (!s || !enough(state, s->templates, t, "templates")) return;
    const Tensor templates = s->templates.slice(0, t);
    const auto& e = s->model.encoder();
    const double gg = double(s->model.token_grid() * s->model.token_grid());
    const double n = double(s->points.size(0)), m = double(t) * gg;
    const double flops = s->model.backbone().flops(t, s->model.image_size()) +
                         cross_view_flops(e, double(t), gg) + lift_pass_flops(e, n, m, false) +
                         gradient_flops(e, n, m);
    run(state, flops, [&] {
        auto obj = s->model.encode_preprocessed(templates, s->points);
        benchmark::DoNotOptimize(obj.surface_points.data());
    });
}

void BM_ModelBackbone(benchmark::State& state) {
    const Setup* s = setup(state);
    if (!s) return;
    const Tensor query = s->queries.slice(0, 1);
    run(state, s->model.backbone().flops(1, s->model.image_size()), [&] {
        auto t = s->model.backbone().forward(query);
        benchmark::DoNotOptimize(t.data());
    });
}

// The decoder's token layers for one query, the NeMO's K/V projection included (PyTorch
// projects it inside every attention call).
void BM_ModelDecoderTokens(benchmark::State& state) {
    const Setup* s = setup(state);
    if (!s) return;
    const auto& td = s->model.token_decoder();
    const int64_t n = s->nemo.features_3d_updated.size(0), gg = s->query_tokens.size(1);
    run(state, td.memory_flops(n) + td.query_flops(gg, n), [&] {
        const auto memory = td.project_memory(s->nemo.features_3d_updated);
        const nets::TokenDecoder::Memory* one[] = {&memory};
        auto kept = td.forward(s->query_tokens, one);
        benchmark::DoNotOptimize(kept.back().data());
    });
}

// The DPT head and the postprocess for one query.
void BM_ModelDptHead(benchmark::State& state) {
    const Setup* s = setup(state);
    if (!s) return;
    const int64_t g = s->model.token_grid();
    run(state, s->head->flops(1, g), [&] {
        auto maps = s->head->forward(s->token_maps, g);
        benchmark::DoNotOptimize(maps.pts3d.data());
    });
}

void BM_ModelCrossView(benchmark::State& state) {
    const Setup* s = setup(state);
    if (!s) return;
    const Tensor tokens = s->model.backbone().forward(s->templates.slice(0, kStageTemplates));
    const double gg = double(tokens.size(1));
    run(state, cross_view_flops(s->model.encoder(), double(kStageTemplates), gg), [&] {
        auto x = s->model.encoder().cross_view(tokens);
        benchmark::DoNotOptimize(x.data());
    });
}

// Point encoder + lifting + UDF, forward only (inference kernels, nothing kept), over the
// cross-view output of 4 templates.
void BM_ModelLiftForward(benchmark::State& state) {
    const Setup* s = setup(state);
    if (!s) return;
    const Encoder& e = s->model.encoder();
    const Tensor& mem = s->cross_view;
    const double n = double(s->points.size(0)), m = double(mem.size(0));
    run(state, lift_pass_flops(e, n, m, false), [&] {
        Tensor x = e.encode_points(s->points);
        for (const auto& l : e.lifting_decoder) x = l.forward(x, l.project_memory(mem));
        for (const auto& l : e.lifting_cross) x = l.forward(x, l.project_memory(mem));
        for (const auto& l : e.lifting_self) x = l.forward(x);
        auto raw = e.udf.forward(x);
        benchmark::DoNotOptimize(raw.data());
    });
}

// Encoder::lift: the forward keeping what the VJPs need, the gradient, surface points and
// features_3d_updated. bench/compare reports gradient = this - BM_ModelLiftForward.
void BM_ModelLift(benchmark::State& state) {
    const Setup* s = setup(state);
    if (!s) return;
    const Encoder& e = s->model.encoder();
    const double n = double(s->points.size(0)), m = double(s->cross_view.size(0));
    run(state, lift_pass_flops(e, n, m, false) + gradient_flops(e, n, m), [&] {
        auto out = e.lift(s->cross_view, s->points);
        benchmark::DoNotOptimize(out.features_3d_updated.data());
    });
}

// Model::load of a whole weights file, warm page cache (the first, untimed load reads it):
// NEMO_BENCH_WEIGHTS (in NEMO_BENCH_PRECISION), and the bundled model (no variable needed).
void load_model(benchmark::State& state, const char* path, const LoadOptions& options) {
    if (!path) return state.SkipWithError("set NEMO_BENCH_WEIGHTS");
    Model::load(path, options);
    for (auto _ : state) {
        Model m = Model::load(path, options);
        benchmark::DoNotOptimize(&m);
    }
    state.counters["MB"] = double(weights::SafeTensorsFile::open(path).data_area().size()) * 1e-6;
}
void BM_ModelLoad(benchmark::State& state) {
    load_model(state, env("NEMO_BENCH_WEIGHTS"), bench_options());
}
void BM_ModelLoadBundled(benchmark::State& state) { load_model(state, NEMO_BUNDLED_WEIGHTS, {}); }

// Process CPU time (all threads) as the CPU time: bench/compare's load-robust ratio.
void model_args(benchmark::internal::Benchmark* b) {
    b->Unit(benchmark::kMillisecond)->UseRealTime()->MeasureProcessCPUTime()->Iterations(1);
}

BENCHMARK(BM_ModelLoad)->Unit(benchmark::kMillisecond)->UseRealTime()->MeasureProcessCPUTime()->Iterations(3);
BENCHMARK(BM_ModelLoadBundled)->Unit(benchmark::kMillisecond)->UseRealTime()->MeasureProcessCPUTime()->Iterations(10);
BENCHMARK(BM_ModelDecode)->Arg(1)->Arg(16)->Apply(model_args);
BENCHMARK(BM_StreamFrame)->Arg(1)->Arg(3)->Apply(model_args);
BENCHMARK(BM_ModelEncode)->Arg(4)->Arg(8)->Apply(model_args);
BENCHMARK(BM_ModelBackbone)->Apply(model_args);
BENCHMARK(BM_ModelDecoderTokens)->Apply(model_args);
BENCHMARK(BM_ModelDptHead)->Apply(model_args);
BENCHMARK(BM_ModelCrossView)->Apply(model_args);
BENCHMARK(BM_ModelLiftForward)->Apply(model_args);
BENCHMARK(BM_ModelLift)->Apply(model_args);

}  // namespace
}  // namespace nemo::bench
