// The full-size check (issue 4): the published vitb14 widths with random weights, made by
// `tests/reference/make_golden.py --full DIR` (420 MB, not committed), stage by stage and
// end to end against the reference's tensors, with the engine's time per stage.
//
// Hidden from CTest and CI (tag [.]): run by scripts/validate-full, which sets
// NEMO_VALIDATE_DIR to that directory; run without it, the test fails.
// Each stage starts from the reference's own input to that stage (as the small golden
// tests do), so an error points at one stage; the end-to-end runs start from raw images.
#include "golden_compare.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <tuple>
#include <vector>

#include "core/timer.hpp"
#include "nets/dpt.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

using nemo::Tensor;

namespace {

// The target for surface points, features and the six maps at vitb14. Stage by
// stage the chain is float32 throughout; 1e-4 leaves room for the longer sums of the
// published widths (d = 768, 12 ViT blocks) over the small models' 1e-5.
constexpr double kBound = 1e-4;
// features_3d_updated from the engine's own surface points: the positional encoding
// amplifies their float32 noise ~30x (reference-model.md section 10); from the reference's
// surface points it is held to kBound.
constexpr double kAmplifiedBound = 1e-3;

// One line per timed stage, parsed by scripts/validate-full.
void report_time(const std::string& stage, double seconds) {
    std::printf("engine time %-28s %8.3f s\n", stage.c_str(), seconds);
}

template <class Fn>
auto timed(const std::string& stage, Fn&& fn) {
    nemo::Stopwatch w;
    auto result = fn();
    report_time(stage, w.seconds());
    return result;
}

}  // namespace

TEST_CASE("golden full: vitb14 random model, stage by stage and end to end", "[.][full]") {
    const char* dir_env = std::getenv("NEMO_VALIDATE_DIR");
    INFO("NEMO_VALIDATE_DIR must name a make_golden.py --full directory (scripts/validate-full)");
    REQUIRE(dir_env != nullptr);
    const std::string dir = dir_env;
    const std::string name = "full";
    const auto inputs = nemo::weights::SafeTensorsFile::open(dir + "/inputs.safetensors");
    const auto enc = nemo::weights::SafeTensorsFile::open(dir + "/encoder.safetensors");
    const auto dec = nemo::weights::SafeTensorsFile::open(dir + "/decoder.safetensors");
    const std::string weights = dir + "/model.safetensors";

    const nemo::Model model = timed("load", [&] { return nemo::Model::load(weights); });
    const int64_t g = model.token_grid();

    // ---- stage by stage ------------------------------------------------------------------
    const Tensor t_bb = timed("encode/backbone", [&] {
        return model.backbone().forward(inputs.load("templates"));
    });
    golden::check(name, "backbone (templates)", "backbone_out", t_bb, enc.load("backbone_out"),
                  kBound);
    const Tensor q_bb = timed("decode/backbone", [&] {
        return model.backbone().forward(inputs.load("queries"));
    });
    golden::check(name, "backbone (queries)", "backbone_out", q_bb, dec.load("backbone_out"),
                  kBound);

    const Tensor cv = timed("encode/cross_view", [&] {
        return model.encoder().cross_view(enc.load("backbone_out"));
    });
    golden::check(name, "cross_view", "cross_view.output", cv, enc.load("cross_view.output"),
                  kBound);

    std::map<std::string, Tensor> seen;
    const nemo::nets::EncoderOutput lifted = timed("encode/lift+udf+gradient", [&] {
        return model.encoder().lift(enc.load("cross_view.output"), inputs.load("sample_points"),
                                    [&](const std::string& stage, const Tensor& t) {
                                        seen[stage] = t.clone();
                                    });
    });
    for (const auto& [stage, t] : seen)
        golden::check(name, stage, stage, t, enc.load(stage), kBound);
    const std::pair<const char*, const Tensor*> results[] = {
        {"features_3d", &lifted.features_3d},     {"distances", &lifted.distances},
        {"gradients_raw", &lifted.gradients_raw}, {"gradients", &lifted.gradients},
        {"surface_points", &lifted.surface_points},
    };
    for (const auto& [tensor, t] : results)
        golden::check(name, "lift (from cross_view.output)", tensor, *t, enc.load(tensor), kBound);
    golden::check(name, "update_features (reference surface points)", "features_3d_updated",
                  model.encoder().update_features(enc.load("features_3d"),
                                                  enc.load("surface_points")),
                  enc.load("features_3d_updated"), kBound);

    const auto& td = model.token_decoder();
    const std::vector<Tensor> kept = timed("decode/tokens", [&] {
        const auto memory = td.project_memory(enc.load("features_3d_updated"));
        const nemo::nets::TokenDecoder::Memory* one[] = {&memory};
        return td.forward(dec.load("backbone_out"), one);
    });
    for (size_t k = 0; k < kept.size(); ++k) {
        const std::string tensor = "tokens." + std::to_string(k);
        golden::check(name, "token decoder", tensor, kept[k], dec.load(tensor), kBound);
    }

    {
        // The DPT head is not exposed by Model; load it on its own from the same file.
        const auto file = nemo::weights::SafeTensorsFile::open(weights);
        nemo::weights::Loader loader(file);
        const auto head =
            nemo::nets::DptHead::load(loader, "dense_xyz_mapping.regression_head.", model.config());
        std::vector<Tensor> tokens;
        for (int k = 0; k < 4; ++k) tokens.push_back(dec.load("tokens." + std::to_string(k)));
        const nemo::DecodedMaps maps = timed("decode/dpt_head", [&] { return head.forward(tokens, g); });
        for (const char* m : golden::kMaps)
            golden::check(name, "dpt head (reference tokens)", m, golden::map_of(maps, m),
                          dec.load(m), kBound);
    }

    // ---- end to end from raw images --------------------------------------------------------
    const nemo::NemoObject obj = timed("encode (end to end)", [&] {
        return model.encode(golden::images_of(inputs.load("template_images")),
                            inputs.load("sample_points"));
    });
    golden::check(name, "encode", "features_3d", obj.features_3d, enc.load("features_3d"), kBound);
    golden::check(name, "encode", "distances", obj.distances, enc.load("distances"), kBound);
    golden::check(name, "encode", "surface_points", obj.surface_points,
                  enc.load("surface_points"), kBound);
    golden::check(name, "encode", "features_3d_updated", obj.features_3d_updated,
                  enc.load("features_3d_updated"), kAmplifiedBound);

    nemo::NemoObject ref = obj;
    ref.features_3d = enc.load("features_3d");
    ref.features_3d_updated = enc.load("features_3d_updated");
    ref.surface_points = enc.load("surface_points");
    ref.distances = enc.load("distances");
    ref.gradients = enc.load("gradients");
    const auto queries = golden::images_of(inputs.load("query_images"));
    const nemo::DecodedMaps from_ref =
        timed("decode (end to end)", [&] { return model.decode(ref, queries); });
    for (const char* m : golden::kMaps)
        golden::check(name, "decode (reference NeMO)", m, golden::map_of(from_ref, m), dec.load(m),
                      kBound);
    const nemo::DecodedMaps from_own = model.decode(obj, queries);
    for (const char* m : golden::kMaps)
        golden::check(name, "encode -> decode", m, golden::map_of(from_own, m), dec.load(m),
                      kBound);
}

// Issue 38's accuracy bounds of the cheaper precisions on the vitb14 model with ordinary
// f32 weights (`make_golden.py --full-f32 FILE`, named by NEMO_VALIDATE_F32; run by
// scripts/validate-full when that file exists): the demo's four templates encoded in f32,
// the held-back template and the scene decoded in each precision, against f32. Measured
// (2026-12-23, the avx512bf16 path): bf16 pts3d 1.64e-2, modal / amodal masks 99.46 / 99.58 %;
// int8 2.30e-2 (2.2x margin), 99.28 / 99.37 % (2.8x margin on the disagreeing pixels).
TEST_CASE("full f32 weights: bf16 and int8 against f32", "[.][full-f32]") {
    const char* path = std::getenv("NEMO_VALIDATE_F32");
    INFO("NEMO_VALIDATE_F32 must name a make_golden.py --full-f32 file (scripts/validate-full)");
    REQUIRE(path != nullptr);
    const std::string demo = std::string(NEMO_TESTS_DIR) + "/../weights/default/demo/";
    const auto image = [&](const std::string& name) {
        return nemo::image_to_tensor(nemo::load_image(demo + name));
    };
    std::vector<Tensor> templates, queries{image("templates/template_4.png"), image("scene.png")};
    for (int i = 0; i < 4; ++i)
        templates.push_back(image("templates/template_" + std::to_string(i) + ".png"));
    const nemo::Model f32 = nemo::Model::load(path);
    const nemo::NemoObject obj = f32.encode(templates, 1500, 0);
    const nemo::DecodedMaps ref = f32.decode(obj, queries);
    // {precision, pts3d relative L2 bound, share of agreeing mask pixels}
    for (const auto& [precision, max_err, min_agree] :
         {std::tuple{nemo::kernels::Precision::bf16, 3e-2, 0.99},
          std::tuple{nemo::kernels::Precision::int8, 5e-2, 0.98}}) {
        nemo::LoadOptions o;
        o.precision = precision;
        const nemo::DecodedMaps maps = nemo::Model::load(path, o).decode(obj, queries);
        const double err = golden::relative_l2(maps.pts3d, ref.pts3d);
        std::printf("full-f32 %s: pts3d relative L2 %.3e (bound %.0e)\n",
                    nemo::kernels::precision_name(precision), err, max_err);
        CHECK(err <= max_err);
        for (const auto& [name, a, b] : {std::tuple{"mask", &maps.mask, &ref.mask},
                                         std::tuple{"mask_full", &maps.mask_full, &ref.mask_full}}) {
            const double frac = golden::mask_agreement(*a, *b);
            std::printf("full-f32 %s: %s agrees on %.2f %% of pixels (bound %.0f %%)\n",
                        nemo::kernels::precision_name(precision), name, 100 * frac, 100 * min_agree);
            CHECK(frac >= min_agree);
        }
    }
}
