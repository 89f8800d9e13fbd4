// Golden tests of the encoder after the backbone (reference-model.md section 6), stage by
// stage against tests/golden/<model>/encoder.safetensors. Each group starts from the
// reference's own input to that group, so a failure points at one stage.
#include "golden_compare.hpp"

#include <map>
#include <string>

#include "nets/encoder.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

using nemo::Tensor;

namespace {

constexpr double kBound = 1e-5;

struct Fixture {
    nemo::weights::SafeTensorsFile model, encoder, inputs;
    nemo::weights::ModelConfig config;
    nemo::nets::Encoder enc;

    explicit Fixture(const std::string& name)
        : model(golden::open(name, "model.safetensors")),
          encoder(golden::open(name, "encoder.safetensors")),
          inputs(golden::open(name, "inputs.safetensors")),
          config(nemo::weights::ModelConfig::from_json(*model.metadata("config"), model.path())) {
        nemo::weights::Loader loader(model);
        enc = nemo::nets::Encoder::load(loader, config);
    }
};

}  // namespace

TEST_CASE("golden encoder cross_view.output", "[golden][encoder]") {
    for (const char* model : golden::kModels) {
        Fixture f(model);
        const Tensor got = f.enc.cross_view(f.encoder.load("backbone_out"));
        golden::check(model, "cross_view", "cross_view.output", got,
                      f.encoder.load("cross_view.output"), kBound);
    }
}

TEST_CASE("golden encoder point encoder, lifting, UDF, gradient, surface points",
          "[golden][encoder]") {
    for (const char* model : golden::kModels) {
        Fixture f(model);
        std::map<std::string, Tensor> seen;
        const auto out = f.enc.lift(f.encoder.load("cross_view.output"),
                                    f.inputs.load("sample_points"),
                                    [&](const std::string& stage, const Tensor& t) {
                                        seen[stage] = t.clone();
                                    });
        // Every intermediate the reference stored must have been produced, and vice versa.
        for (const std::string& name : f.encoder.names()) {
            if (name.rfind("point_encoder.", 0) != 0 && name.rfind("lifting.", 0) != 0) continue;
            INFO(model << ": reference tensor " << name);
            REQUIRE(seen.count(name) == 1);
            golden::check(model, name, name, seen[name], f.encoder.load(name), kBound);
        }
        for (const auto& [stage, t] : seen) {
            INFO(model << ": engine stage " << stage);
            CHECK(f.encoder.contains(stage));
        }
        const std::pair<const char*, const Tensor*> results[] = {
            {"features_3d", &out.features_3d},       {"distances", &out.distances},
            {"gradients_raw", &out.gradients_raw},   {"gradients", &out.gradients},
            {"surface_points", &out.surface_points},
        };
        for (const auto& [name, t] : results)
            golden::check(model, name, name, *t, f.encoder.load(name), kBound);
    }
}

// From the reference's surface points: the positional encoding amplifies float noise in
// surface_points ~30x (reference-model.md section 10), so the chained value is not compared.
TEST_CASE("golden encoder features_3d_updated", "[golden][encoder]") {
    for (const char* model : golden::kModels) {
        Fixture f(model);
        const Tensor got = f.enc.update_features(f.encoder.load("features_3d"),
                                                 f.encoder.load("surface_points"));
        golden::check(model, "features_3d_updated", "features_3d_updated", got,
                      f.encoder.load("features_3d_updated"), kBound);
    }
}
