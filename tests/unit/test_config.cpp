// ModelConfig::from_json: the nested checkpoint config, every field read and checked.
#include <catch2/catch.hpp>
#include <cmath>
#include <nlohmann/json.hpp>

#include "core/error.hpp"
#include "weights/config.hpp"

using nemo::weights::ModelConfig;
using json = nlohmann::json;

namespace {

// Shaped like a converted hyper_parameters.config, with fields the engine does not read.
json sample() {
    return json::parse(R"({
      "dataset": {"img_size": 224, "name": "ycbv", "augment": {"flip": true}},
      "model": {
        "backbone_name": "dinov2", "backbone_type": "vitb14", "backbone_out_dim": 768,
        "pos_enc_length": 36, "encoder_layers": 4, "lifting_decoder_layers": 2,
        "lifting_cross_attention_layers": 1, "lifting_self_attention_layers": 3,
        "norm_first": false, "use_flash_attn": false, "decoder_layers": 2,
        "cross_attention_layers": 1, "self_attention_layers": 1, "head_type": "dpt",
        "dpt_output_channel": 8, "dpt_depth_mode": ["tanh", "-inf", "inf"],
        "dpt_conf_mode": ["tanh", 1, 2.5], "patch_size": 14, "num_points": 1500
      },
      "trainer": {"lr": 1e-4}
    })");
}

std::string error_of(const json& j) {
    try {
        ModelConfig::from_json(j.dump(), "w.safetensors");
    } catch (const nemo::Error& e) {
        return e.what();
    }
    return "";
}

}  // namespace

TEST_CASE("config: every field is read from the nested JSON", "[weights]") {
    const ModelConfig c = ModelConfig::from_json(sample().dump(), "w.safetensors");
    CHECK(c.img_size == 224);
    CHECK(c.backbone_name == "dinov2");
    CHECK(c.backbone_type == "vitb14");
    CHECK(c.backbone_out_dim == 768);
    CHECK(c.pos_enc_length == 36);
    CHECK(c.encoder_layers == 4);
    CHECK(c.lifting_decoder_layers == 2);
    CHECK(c.lifting_cross_attention_layers == 1);
    CHECK(c.lifting_self_attention_layers == 3);
    CHECK(!c.norm_first);
    CHECK(!c.use_flash_attn);
    CHECK(c.decoder_layers == 2);
    CHECK(c.cross_attention_layers == 1);
    CHECK(c.self_attention_layers == 1);
    CHECK(c.head_type == "dpt");
    CHECK(c.dpt_output_channel == 8);
    CHECK(c.dpt_depth_mode.name == "tanh");
    CHECK(c.dpt_depth_mode.vmin == -INFINITY);
    CHECK(c.dpt_depth_mode.vmax == INFINITY);
    CHECK(c.dpt_conf_mode.name == "tanh");
    CHECK(c.dpt_conf_mode.vmin == 1.0);
    CHECK(c.dpt_conf_mode.vmax == 2.5);
    CHECK(c.patch_size == 14);

    json j = sample();
    j["model"]["norm_first"] = true;
    j["model"]["pos_enc_length"] = 0;
    j["model"]["dpt_conf_mode"] = {"exp", "nan", 1e9};
    const ModelConfig d = ModelConfig::from_json(j.dump(), "x");
    CHECK(d.norm_first);
    CHECK(d.pos_enc_length == 0);
    CHECK(std::isnan(d.dpt_conf_mode.vmin));
    CHECK(d.dpt_conf_mode.vmax == 1e9);
}

TEST_CASE("config: missing or mistyped fields name the field and the file", "[weights]") {
    struct Case {
        const char* what;
        std::function<void(json&)> edit;
        std::vector<std::string> must_name;
    };
    const std::vector<Case> cases = {
        {"missing model field", [](json& j) { j["model"].erase("encoder_layers"); },
         {"missing field model.encoder_layers"}},
        {"missing dataset", [](json& j) { j.erase("dataset"); }, {"missing field dataset"}},
        {"dataset not an object", [](json& j) { j["dataset"] = 224; },
         {"dataset", "not an object", "dataset.img_size"}},
        {"int as string", [](json& j) { j["model"]["decoder_layers"] = "2"; },
         {"model.decoder_layers", "string", "integer"}},
        {"int as float", [](json& j) { j["dataset"]["img_size"] = 224.0; },
         {"dataset.img_size", "integer"}},
        {"negative count", [](json& j) { j["model"]["self_attention_layers"] = -1; },
         {"model.self_attention_layers", "-1", "at least 0"}},
        {"zero patch size", [](json& j) { j["model"]["patch_size"] = 0; },
         {"model.patch_size", "at least 1"}},
        {"int too large", [](json& j) { j["model"]["backbone_out_dim"] = 1ull << 40; },
         {"model.backbone_out_dim"}},
        {"bool as int", [](json& j) { j["model"]["norm_first"] = 0; },
         {"model.norm_first", "true or false"}},
        {"string as number", [](json& j) { j["model"]["head_type"] = 1; },
         {"model.head_type", "a string"}},
        {"unknown head", [](json& j) { j["model"]["head_type"] = "conv"; },
         {"model.head_type", "conv", "dpt, linear"}},
        {"unknown backbone", [](json& j) { j["model"]["backbone_type"] = "vitx14"; },
         {"model.backbone_type", "vitx14"}},
        {"mode not a list", [](json& j) { j["model"]["dpt_depth_mode"] = "tanh"; },
         {"model.dpt_depth_mode", "[name, vmin, vmax]"}},
        {"mode too short", [](json& j) { j["model"]["dpt_conf_mode"] = {"exp", 1}; },
         {"model.dpt_conf_mode"}},
        {"mode bad bound", [](json& j) { j["model"]["dpt_conf_mode"] = {"exp", 1, "infinity"}; },
         {"model.dpt_conf_mode[2]", "infinity"}},
        {"mode bound null", [](json& j) { j["model"]["dpt_conf_mode"] = {"exp", nullptr, 2}; },
         {"model.dpt_conf_mode[1]", "null"}},
        {"img_size not a multiple of patch", [](json& j) { j["dataset"]["img_size"] = 225; },
         {"dataset.img_size 225", "model.patch_size 14"}},
        {"pos_enc_length not a multiple of 6", [](json& j) { j["model"]["pos_enc_length"] = 32; },
         {"model.pos_enc_length 32"}},
        {"not an object", [](json& j) { j = json::array({1, 2}); }, {"not an object"}},
    };
    for (const Case& c : cases) {
        INFO("case: " << c.what);
        json j = sample();
        c.edit(j);
        const std::string msg = error_of(j);
        INFO("message: " << msg);
        REQUIRE_THAT(msg, Catch::Contains("w.safetensors"));
        for (const std::string& s : c.must_name) REQUIRE_THAT(msg, Catch::Contains(s));
    }
    REQUIRE_THROWS_WITH(ModelConfig::from_json("{\"dataset\": ", "f.bin"),
                        Catch::Contains("f.bin") && Catch::Contains("not valid JSON"));
    REQUIRE_THROWS_WITH(ModelConfig::from_json("", "f.bin"), Catch::Contains("not valid JSON"));
    REQUIRE_NOTHROW(ModelConfig::from_json(sample().dump(), "w.safetensors"));
}
