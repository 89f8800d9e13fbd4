// Golden tests of the image path: preprocessing, the DINOv2 backbone and backbone_out,
// stage by stage against the PyTorch reference (tests/reference/make_golden.py).
#include "golden_compare.hpp"

#include <vector>

#include "nets/preprocess.hpp"
#include "nets/vit.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

using nemo::Tensor;

namespace {

constexpr double kBound = 1e-5;

struct Loaded {
    nemo::weights::SafeTensorsFile file;
    nemo::weights::ModelConfig config;
    nemo::nets::Backbone backbone;
};

Loaded load_backbone(const std::string& model) {
    auto file = golden::open(model, "model.safetensors");
    const auto config = nemo::weights::ModelConfig::from_json(*file.metadata("config"), file.path());
    nemo::weights::Loader loader(file);
    auto bb = nemo::nets::Backbone::load(loader, config.backbone_out_dim, config.img_size);
    return {file, config, std::move(bb)};
}

// Preprocesses each image of raw [t, H, W, 3] on its own, as the engine's callers do.
Tensor preprocess_all(const Tensor& raw, int64_t side) {
    std::vector<Tensor> images;
    for (int64_t i = 0; i < raw.size(0); ++i) images.push_back(raw[i]);
    return nemo::preprocess_images(images, side);
}

}  // namespace

TEST_CASE("golden preprocess: templates and queries", "[golden][preprocess]") {
    for (const char* model : golden::kModels) {
        const auto file = golden::open(model, "model.safetensors");
        const auto config = nemo::weights::ModelConfig::from_json(*file.metadata("config"), file.path());
        const auto inputs = golden::open(model, "inputs.safetensors");
        golden::check(model, "preprocess", "templates",
                      preprocess_all(inputs.load("template_images"), config.img_size),
                      inputs.load("templates"), kBound);
        golden::check(model, "preprocess", "queries",
                      preprocess_all(inputs.load("query_images"), config.img_size),
                      inputs.load("queries"), kBound);
    }
}

TEST_CASE("golden backbone.pos_embed", "[golden][backbone]") {
    for (const char* model : golden::kModels) {
        const Loaded m = load_backbone(model);
        const int64_t g = m.config.img_size / m.backbone.patch_size();
        const auto enc = golden::open(model, "encoder.safetensors");
        golden::check(model, "backbone", "backbone.pos_embed", m.backbone.pos_embed(g),
                      enc.load("backbone.pos_embed"), kBound);
    }
}

TEST_CASE("golden backbone.tokens (templates)", "[golden][backbone]") {
    for (const char* model : golden::kModels) {
        const Loaded m = load_backbone(model);
        const auto inputs = golden::open(model, "inputs.safetensors");
        const auto enc = golden::open(model, "encoder.safetensors");
        golden::check(model, "backbone", "backbone.tokens",
                      m.backbone.vit_tokens(inputs.load("templates")),
                      enc.load("backbone.tokens"), kBound);
    }
}

TEST_CASE("golden backbone_out (templates and queries)", "[golden][backbone]") {
    for (const char* model : golden::kModels) {
        const Loaded m = load_backbone(model);
        const int64_t g = m.config.img_size / m.backbone.patch_size();
        const auto inputs = golden::open(model, "inputs.safetensors");
        const auto enc = golden::open(model, "encoder.safetensors");
        const auto dec = golden::open(model, "decoder.safetensors");
        // backbone_out alone, from the reference's ViT tokens.
        golden::check(model, "backbone_out", "backbone_out (from reference tokens)",
                      m.backbone.project(enc.load("backbone.tokens"), g),
                      enc.load("backbone_out"), kBound);
        // The whole image path on preprocessed templates and queries.
        golden::check(model, "backbone+backbone_out", "backbone_out (templates)",
                      m.backbone.forward(inputs.load("templates")), enc.load("backbone_out"),
                      kBound);
        golden::check(model, "backbone+backbone_out", "backbone_out (queries)",
                      m.backbone.forward(inputs.load("queries")), dec.load("backbone_out"),
                      kBound);
    }
}
