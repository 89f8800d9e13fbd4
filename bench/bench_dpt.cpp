// BM_DptHead/<g>: the DPT head (DptHead::forward, postprocess included) on one image at
// the published widths (d 768, F 256, head 128 / 32, C 8, P 14) with random weights.
// GFLOPS counts the floating-point operations the engine executes (DptHead::flops);
// GFLOP is that count per image.
#include <benchmark/benchmark.h>

#include <cmath>
#include <filesystem>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <unistd.h>

#include "bench/peak.hpp"
#include "nets/dpt.hpp"
#include "weights/safetensors.hpp"

namespace {

// Writes random weights of the published head to a temporary file and loads them.
std::unique_ptr<nemo::nets::DptHead> make_head() {
    const int64_t d = 768, f = 256, c = 8, p = 14;
    std::mt19937 rng(1);
    nemo::weights::SafeTensorsWriter w;
    auto add = [&](const std::string& name, std::vector<int64_t> shape, int64_t fan_in) {
        nemo::Tensor t(shape);
        std::normal_distribution<float> n(0.0f, 1.0f / std::sqrt(float(fan_in)));
        for (float& v : t.values()) v = n(rng);
        w.add("h.dpt." + name, t);
    };
    auto conv = [&](const std::string& name, int64_t cout, int64_t cin, int64_t k, bool bias) {
        add(name + ".weight", {cout, cin, k, k}, cin * k * k);
        if (bias) add(name + ".bias", {cout}, cin * k * k);
    };
    for (int k = 1; k <= 4; ++k) conv("act_" + std::to_string(k) + "_prescale.0", d, d, 1, true);
    add("act_1_prescale.1.weight", {d, d, 4, 4}, d);
    add("act_1_prescale.1.bias", {d}, d);
    add("act_2_prescale.1.weight", {d, d, 2, 2}, d);
    add("act_2_prescale.1.bias", {d}, d);
    conv("act_4_prescale.1", d, d, 3, true);
    for (int k = 1; k <= 4; ++k) {
        const std::string rn = "scratch.refinenet" + std::to_string(k) + ".";
        conv("scratch.layer" + std::to_string(k) + "_rn", f, d, 3, false);
        for (int u = (k == 4 ? 2 : 1); u <= 2; ++u)
            for (int cv = 1; cv <= 2; ++cv)
                conv(rn + "resConfUnit" + std::to_string(u) + ".conv" + std::to_string(cv), f, f,
                     3, true);
        conv(rn + "out_conv", f, f, 1, true);
    }
    conv("head.0", f / 2, f, 3, true);
    conv("head.2", 32, f / 2, 3, true);
    conv("head.4", c, 32, 1, true);
    add("patch_linear.weight", {c * p * p, c * 256}, c * 256);
    add("patch_linear.bias", {c * p * p}, c * 256);
    const auto path = std::filesystem::temp_directory_path() /
                      ("nemo_bench_dpt_" + std::to_string(::getpid()) + ".safetensors");
    w.write(path.string());
    const auto file = nemo::weights::SafeTensorsFile::open(path.string());
    nemo::weights::Loader loader(file);
    nemo::weights::ModelConfig config;
    config.patch_size = int(p);
    config.dpt_depth_mode = {"exp", -INFINITY, INFINITY};
    config.dpt_conf_mode = {"exp", 1.0, INFINITY};
    auto head = std::make_unique<nemo::nets::DptHead>(
        nemo::nets::DptHead::load(loader, "h.", config));
    loader.finish();
    std::filesystem::remove(path);
    return head;
}

const nemo::nets::DptHead& head() {
    static const std::unique_ptr<nemo::nets::DptHead> h = make_head();
    return *h;
}

void BM_DptHead(benchmark::State& state) {
    const int64_t g = state.range(0);
    const auto& h = head();
    std::mt19937 rng(2);
    std::normal_distribution<float> n01(0.0f, 1.0f);
    std::vector<nemo::Tensor> tokens;
    for (int k = 0; k < 4; ++k) {
        nemo::Tensor t({1, g * g, 768});
        for (float& v : t.values()) v = n01(rng);
        tokens.push_back(t);
    }
    nemo::bench::run_flops(state, h.flops(1, g), [&] {
        auto maps = h.forward(tokens, g);
        benchmark::DoNotOptimize(maps.pts3d.data());
    });
    state.counters["GFLOP"] = h.flops(1, g) * 1e-9;
}

}  // namespace

BENCHMARK(BM_DptHead)->Arg(16)->Unit(benchmark::kMillisecond)->UseRealTime();
