// End-to-end golden tests of the public Model: load the weights file, encode the raw
// template images, decode the raw query images, against the PyTorch reference.
#include "golden_compare.hpp"

#include <algorithm>
#include <thread>
#include <vector>

#include "core/error.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"

using nemo::Tensor;

namespace {

// Stages the engine reproduces to float32 rounding, the end-to-end maps included
// (measured on both models: at most 2.1e-6 relative L2 for maps decoded from the engine's
// own NeMO, the same as from the reference's NeMO).
constexpr double kBound = 1e-5;
// features_3d_updated of the engine's own encode. The positional encoding amplifies the
// float32 noise of surface_points ~30x into it (reference-model.md section 10: two correct
// runs differ by 4e-5). Measured here 1.4e-5 to 1.7e-5 on postnorm_posenc (the model with a
// positional encoding; 5e-7 without). The encoder's golden test compares this tensor from
// the reference's surface points at 1e-5; 1e-4 bounds the amplified noise with 2.5x
// headroom over the reference's own run-to-run figure, while a wrong stage gives > 1e-2.
constexpr double kAmplifiedBound = 1e-4;

// The reference's NeMO, made to belong to `model`.
nemo::NemoObject reference_nemo(const std::string& model_name, const nemo::Model& model) {
    const auto enc = golden::open(model_name, "encoder.safetensors");
    const auto inputs = golden::open(model_name, "inputs.safetensors");
    nemo::NemoObject o;
    o.surface_points = enc.load("surface_points");
    o.features_3d = enc.load("features_3d");
    o.features_3d_updated = enc.load("features_3d_updated");
    o.sample_points = inputs.load("sample_points");
    o.distances = enc.load("distances");
    o.gradients = enc.load("gradients");
    o.model_fingerprint = model.identity();
    o.num_templates = int(inputs.info("template_images").shape[0]);
    o.image_size = int(model.image_size());
    return o;
}

void check_maps(const std::string& model, const std::string& stage,
                const nemo::DecodedMaps& got, const nemo::weights::SafeTensorsFile& want,
                double bound) {
    for (const char* name : golden::kMaps)
        golden::check(model, stage, name, golden::map_of(got, name), want.load(name), bound);
}

}  // namespace

TEST_CASE("golden model: load checks the whole weights file", "[golden][model]") {
    for (const char* name : golden::kModels) {
        const nemo::Model model = nemo::Model::load(golden::model_file(name, "model.safetensors"));
        INFO(name);
        CHECK(model.identity().size() == 16);
        CHECK(model.image_size() == model.config().img_size);
        CHECK(model.token_grid() * model.backbone().patch_size() == model.image_size());
    }
    // A file that is not a model is refused by its format.
    CHECK_THROWS_AS(nemo::Model::load(golden::model_file("prenorm_bnout", "inputs.safetensors")),
                    nemo::Error);
}

TEST_CASE("golden model: encode raw templates -> NeMO", "[golden][model]") {
    for (const char* name : golden::kModels) {
        const nemo::Model model = nemo::Model::load(golden::model_file(name, "model.safetensors"));
        const auto inputs = golden::open(name, "inputs.safetensors");
        const auto enc = golden::open(name, "encoder.safetensors");
        const nemo::NemoObject obj = model.encode(golden::images_of(inputs.load("template_images")),
                                                  inputs.load("sample_points"));
        CHECK(obj.model_fingerprint == model.identity());
        CHECK(obj.num_templates == int(inputs.info("template_images").shape[0]));
        golden::check(name, "encode", "features_3d", obj.features_3d, enc.load("features_3d"),
                      kBound);
        golden::check(name, "encode", "distances", obj.distances, enc.load("distances"), kBound);
        golden::check(name, "encode", "surface_points", obj.surface_points,
                      enc.load("surface_points"), kBound);
        // Amplified by the positional encoding, see kAmplifiedBound.
        golden::check(name, "encode", "features_3d_updated", obj.features_3d_updated,
                      enc.load("features_3d_updated"), kAmplifiedBound);
    }
}

TEST_CASE("golden model: decode raw queries with the reference NeMO", "[golden][model]") {
    for (const char* name : golden::kModels) {
        const nemo::Model model = nemo::Model::load(golden::model_file(name, "model.safetensors"));
        const auto inputs = golden::open(name, "inputs.safetensors");
        const auto dec = golden::open(name, "decoder.safetensors");
        const nemo::NemoObject obj = reference_nemo(name, model);
        const auto queries = golden::images_of(inputs.load("query_images"));
        check_maps(name, "decode (reference NeMO)", model.decode(obj, queries), dec, kBound);

        // Several NeMOs x queries in one NeMO-major batch: rows k * Q + q.
        const nemo::NemoObject objs[] = {obj, obj};
        const nemo::DecodedMaps both = model.decode(objs, queries);
        const int64_t Q = int64_t(queries.size());
        for (const char* m : golden::kMaps) {
            golden::check(name, "decode (NeMO-major batch, NeMO 0)", m,
                          golden::map_of(both, m).slice(0, Q), dec.load(m), kBound);
            golden::check(name, "decode (NeMO-major batch, NeMO 1)", m,
                          golden::map_of(both, m).slice(Q, 2 * Q), dec.load(m), kBound);
        }
    }
}

TEST_CASE("golden model: encode -> decode end to end", "[golden][model]") {
    for (const char* name : golden::kModels) {
        const nemo::Model model = nemo::Model::load(golden::model_file(name, "model.safetensors"));
        const auto inputs = golden::open(name, "inputs.safetensors");
        const auto dec = golden::open(name, "decoder.safetensors");
        const nemo::NemoObject obj = model.encode(golden::images_of(inputs.load("template_images")),
                                                  inputs.load("sample_points"));
        check_maps(name, "encode -> decode", model.decode(obj, golden::images_of(inputs.load("query_images"))),
                   dec, kBound);
    }
}

TEST_CASE("golden model: a NeMO of other weights needs force", "[golden][model]") {
    const char* name = golden::kModels[0];
    const nemo::Model model = nemo::Model::load(golden::model_file(name, "model.safetensors"));
    const auto inputs = golden::open(name, "inputs.safetensors");
    const auto dec = golden::open(name, "decoder.safetensors");
    nemo::NemoObject obj = reference_nemo(name, model);
    obj.model_fingerprint = "0123456789abcdef";
    const auto queries = golden::images_of(inputs.load("query_images"));
    try {
        model.decode(obj, queries);
        FAIL("decoding a NeMO with another model fingerprint did not throw");
    } catch (const nemo::Error& e) {
        const std::string msg = e.what();
        CHECK(msg.find("0123456789abcdef") != std::string::npos);
        CHECK(msg.find(model.identity()) != std::string::npos);
    }
    check_maps(name, "decode (forced)", model.decode(obj, queries, {.force = true}), dec, kBound);
}

TEST_CASE("golden model: one model decodes from several threads at once", "[golden][model]") {
    const char* name = golden::kModels[1];
    const nemo::Model model = nemo::Model::load(golden::model_file(name, "model.safetensors"));
    const auto inputs = golden::open(name, "inputs.safetensors");
    const auto dec = golden::open(name, "decoder.safetensors");
    const nemo::NemoObject obj = reference_nemo(name, model);
    const auto queries = golden::images_of(inputs.load("query_images"));
    std::vector<nemo::DecodedMaps> results(3);
    std::vector<std::string> errors(results.size());
    std::vector<std::thread> threads;
    for (size_t i = 0; i < results.size(); ++i)
        threads.emplace_back([&, i] {
            try {
                results[i] = model.decode(obj, queries);
            } catch (const std::exception& e) {
                errors[i] = e.what();
            }
        });
    for (auto& t : threads) t.join();
    for (size_t i = 0; i < results.size(); ++i) {
        INFO("thread " << i << ": " << errors[i]);
        REQUIRE(errors[i].empty());
        check_maps(name, "decode (thread " + std::to_string(i) + ")", results[i], dec, kBound);
    }
}

namespace {

// A copy of a golden model file with tensors added, dropped or replaced.
std::string edited_model(const std::string& model, const std::string& out_name,
                         const std::vector<std::pair<std::string, Tensor>>& put,
                         const std::vector<std::string>& drop) {
    const auto file = golden::open(model, "model.safetensors");
    nemo::weights::SafeTensorsWriter w;
    for (const auto& name : file.names()) {
        bool skip = std::find(drop.begin(), drop.end(), name) != drop.end();
        for (const auto& p : put) skip = skip || p.first == name;
        if (!skip) w.add(name, file.load(name));
    }
    for (const auto& p : put) w.add(p.first, p.second);
    for (const auto& [k, v] : file.metadata()) w.set_metadata(k, v);
    const std::string path = std::string(NEMO_BUILD_DIR) + "/" + out_name;
    w.write(path);
    return path;
}

std::string load_error(const std::string& path) {
    try {
        nemo::Model::load(path);
    } catch (const nemo::Error& e) {
        return e.what();
    }
    return "";
}

}  // namespace

TEST_CASE("golden model: unsupported DINOv2 variants are refused by name", "[golden][model]") {
    const char* name = golden::kModels[1];
    const auto file = golden::open(name, "model.safetensors");
    const int64_t D = file.info("backbone.cls_token").shape[2];
    const std::string reg = load_error(edited_model(
        name, "decoder_test_registers.safetensors", {{"backbone.register_tokens", Tensor({1, 4, D})}},
        {}));
    INFO(reg);
    CHECK(reg.find("backbone.register_tokens") != std::string::npos);
    CHECK(reg.find("unsupported") != std::string::npos);
    const std::string swiglu = load_error(edited_model(
        name, "decoder_test_swiglu.safetensors",
        {{"backbone.blocks.0.mlp.w12.weight", Tensor({2 * 4 * D, D})}}, {}));
    INFO(swiglu);
    CHECK(swiglu.find("backbone.blocks.0.mlp.w12.weight") != std::string::npos);
    CHECK(swiglu.find("SwiGLU") != std::string::npos);
}

TEST_CASE("golden model: load reports every problem of a file at once", "[golden][model]") {
    const char* name = golden::kModels[0];
    const std::string msg = load_error(edited_model(
        name, "decoder_test_broken.safetensors",
        {{"dense_xyz_mapping.decoder.0.linear1.bias", Tensor({3})},
         {"an.extra.tensor", Tensor({2})}},
        {"backbone.norm.weight", "nemo.nudf.skip_mlp.output_layer.bias"}));
    INFO(msg);
    CHECK(msg.find("backbone.norm.weight") != std::string::npos);
    CHECK(msg.find("nemo.nudf.skip_mlp.output_layer.bias") != std::string::npos);
    CHECK(msg.find("dense_xyz_mapping.decoder.0.linear1.bias") != std::string::npos);
    CHECK(msg.find("an.extra.tensor") != std::string::npos);
}
