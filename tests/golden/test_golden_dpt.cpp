// Golden tests of the DPT head (reference-model.md 7.3-7.4), from the reference's kept
// token maps tokens.<k>: every prescale branch, scratch conv, refinenet, the head, the
// re-tiled raw map and the six postprocessed maps, against tests/golden/<model>/.
#include "golden_compare.hpp"

#include <cmath>
#include <string>
#include <vector>

#include "nets/dpt.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

using nemo::Tensor;

namespace {

constexpr double kBound = 1e-5;

struct Run {
    nemo::nets::DptTrace trace;
    Tensor raw;
    nemo::nets::DecodedMaps maps;
    nemo::weights::SafeTensorsFile decoder;
};

Run run_head(const std::string& model, int64_t chunk = 0) {
    auto file = golden::open(model, "model.safetensors");
    const auto config =
        nemo::weights::ModelConfig::from_json(*file.metadata("config"), file.path());
    nemo::weights::Loader loader(file);
    auto head = nemo::nets::DptHead::load(loader, "dense_xyz_mapping.regression_head.", config);
    head.set_batch_chunk(chunk);
    auto decoder = golden::open(model, "decoder.safetensors");
    std::vector<Tensor> tokens;
    for (int k = 0; k < 4; ++k) tokens.push_back(decoder.load("tokens." + std::to_string(k)));
    const int64_t g = int64_t(std::lround(std::sqrt(double(tokens[0].size(1)))));
    Run r{{}, {}, {}, std::move(decoder)};
    r.raw = head.forward_raw(tokens, g, &r.trace);
    r.maps = head.forward(tokens, g);
    return r;
}

}  // namespace

TEST_CASE("golden dpt stages: act_k, layer_k_rn, path_k, head, raw", "[golden][dpt]") {
    for (const char* model : golden::kModels) {
        const Run r = run_head(model);
        for (int k = 0; k < 4; ++k) {
            const std::string s = std::to_string(k + 1);
            golden::check(model, "dpt act_" + s, "dpt.act_" + s, r.trace.act[size_t(k)],
                          r.decoder.load("dpt.act_" + s), kBound);
            golden::check(model, "dpt layer_" + s + "_rn", "dpt.layer_" + s + "_rn",
                          r.trace.layer_rn[size_t(k)], r.decoder.load("dpt.layer_" + s + "_rn"),
                          kBound);
        }
        for (int k = 3; k >= 0; --k) {
            const std::string s = std::to_string(k + 1);
            golden::check(model, "dpt refinenet" + s, "dpt.path_" + s, r.trace.path[size_t(k)],
                          r.decoder.load("dpt.path_" + s), kBound);
        }
        golden::check(model, "dpt head", "dpt.head", r.trace.head, r.decoder.load("dpt.head"),
                      kBound);
        golden::check(model, "dpt patch_linear", "dpt.raw", r.raw, r.decoder.load("dpt.raw"),
                      kBound);
    }
}

TEST_CASE("golden dpt postprocessed maps", "[golden][dpt]") {
    for (const char* model : golden::kModels) {
        const Run r = run_head(model);
        const std::pair<const char*, const Tensor*> maps[] = {
            {"pts3d", &r.maps.pts3d},
            {"conf", &r.maps.conf},
            {"depth_scaled", &r.maps.depth_scaled},
            {"depth_scaled_conf", &r.maps.depth_scaled_conf},
            {"mask", &r.maps.mask},
            {"mask_full", &r.maps.mask_full},
        };
        for (const auto& [name, got] : maps)
            golden::check(model, "dpt postprocess", name, *got, r.decoder.load(name), kBound);
    }
}

TEST_CASE("golden dpt one image per pass", "[golden][dpt]") {
    for (const char* model : golden::kModels) {
        const Run r = run_head(model, 1);
        REQUIRE(r.raw.size(0) > 1);  // several passes
        golden::check(model, "dpt act_1 (1 image/pass)", "dpt.act_1", r.trace.act[0],
                      r.decoder.load("dpt.act_1"), kBound);
        golden::check(model, "dpt layer_1_rn (1 image/pass)", "dpt.layer_1_rn",
                      r.trace.layer_rn[0], r.decoder.load("dpt.layer_1_rn"), kBound);
        golden::check(model, "dpt refinenet1 (1 image/pass)", "dpt.path_1", r.trace.path[0],
                      r.decoder.load("dpt.path_1"), kBound);
        golden::check(model, "dpt head (1 image/pass)", "dpt.head", r.trace.head,
                      r.decoder.load("dpt.head"), kBound);
        golden::check(model, "dpt patch_linear (1 image/pass)", "dpt.raw", r.raw,
                      r.decoder.load("dpt.raw"), kBound);
        golden::check(model, "dpt postprocess (1 image/pass)", "mask_full", r.maps.mask_full,
                      r.decoder.load("mask_full"), kBound);
    }
}
