// End to end on the bundled trained model (weights/default, docs/training.md) and the demo's
// held-out object (weights/default/demo, scripts/make_demo_images.py: a shape and texture
// the model never saw): encode four templates as scripts/demo does, then segment the held-back
// fifth template and the scene's box crop, and detect the object in the whole scene, against
// the ground truth. The bounds are the measured values with headroom (docs/training.md, "The
// bundled model"); the random model this one replaced fails every one of them.
//
// No pose check: this model's confidence never reaches the pose threshold (docs/training.md),
// so `nemo pose` refuses every crop with "too few confident points".
#include <catch2/catch.hpp>

#include <cmath>
#include <fstream>
#include <string>
#include <tuple>
#include <vector>

#include <nlohmann/json.hpp>

#include "../golden/golden_compare.hpp"
#include "core/image.hpp"
#include "geometry/detect.hpp"
#include "geometry/pose.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"

using nemo::Tensor;
namespace g = nemo::geometry;

namespace {

const std::string kWeights = std::string(NEMO_TESTS_DIR) + "/../weights/default/model.safetensors";
const std::string kDemo = std::string(NEMO_TESTS_DIR) + "/../weights/default/demo";

// Measured on this case (21:25 UTC, identical on the avx512, avx2 and generic paths):
// template_4 amodal IoU 0.949, scene-box amodal IoU 0.842, one detection with box IoU 0.484.
// The random model this one replaced: scene-box IoU 0.29, no detection. Bounds below leave
// headroom for numeric differences between machines, not for a worse model.
constexpr double kMinTemplateIou = 0.85;
constexpr double kMinSceneCropIou = 0.70;
constexpr double kMinBoxIou = 0.35;

nlohmann::json read_json(const std::string& path) {
    std::ifstream f(path);
    REQUIRE(f.good());
    return nlohmann::json::parse(f);
}

// Mask IoU of prob > 0.5 against a 0/255 ground-truth mask of the same size.
double mask_iou(const Tensor& prob, const nemo::RgbImage& truth) {
    REQUIRE(prob.size(0) == truth.height);
    REQUIRE(prob.size(1) == truth.width);
    int64_t inter = 0, uni = 0;
    for (int64_t i = 0; i < prob.numel(); ++i) {
        const bool a = prob.data()[i] > 0.5f, b = truth.pixels[size_t(i) * 3] > 127;
        inter += a && b;
        uni += a || b;
    }
    return uni ? double(inter) / double(uni) : 1.0;
}

// The S x S crop frame of a square box: nearest resampling of the truth inside the box.
nemo::RgbImage crop_truth(const nemo::RgbImage& truth, const g::Box& box, int S) {
    nemo::RgbImage out{S, S, std::vector<uint8_t>(size_t(S) * S * 3, 0)};
    const auto src = g::nearest_source_indices(int(box.width()), S);
    for (int y = 0; y < S; ++y)
        for (int x = 0; x < S; ++x) {
            const int sx = int(box.x0) + src[size_t(x)], sy = int(box.y0) + src[size_t(y)];
            if (sx < 0 || sy < 0 || sx >= truth.width || sy >= truth.height) continue;
            for (int c = 0; c < 3; ++c)
                out.pixels[(size_t(y) * S + x) * 3 + c] =
                    truth.pixels[(size_t(sy) * truth.width + sx) * 3 + c];
        }
    return out;
}

double box_iou(const g::Box& a, const g::Box& b) {
    const double ix = std::max(0.0, std::min(a.x1, b.x1) - std::max(a.x0, b.x0));
    const double iy = std::max(0.0, std::min(a.y1, b.y1) - std::max(a.y0, b.y0));
    const double u = a.width() * a.height() + b.width() * b.height() - ix * iy;
    return u > 0 ? ix * iy / u : 0.0;
}

// The held-out object's encode as scripts/demo, and the amodal IoUs of the held-back
// template and of the scene's box crop against the ground truth.
struct HeldOut {
    nemo::NemoObject obj;
    Tensor scene;
    g::Box box;
    double template_iou = 0, scene_crop_iou = 0;
};

Tensor demo_image(const std::string& name) {
    return nemo::image_to_tensor(nemo::load_image(kDemo + "/" + name));
}

HeldOut held_out(const nemo::Model& m) {
    HeldOut h;
    std::vector<Tensor> templates;
    for (int i = 0; i < 4; ++i)
        templates.push_back(demo_image("templates/template_" + std::to_string(i) + ".png"));
    h.obj = m.encode(templates, 1500, 0);  // as scripts/demo
    h.scene = demo_image("scene.png");
    const nlohmann::json meta = read_json(kDemo + "/scene.json");
    const auto& b = meta["box"];
    h.box = {b[0].get<double>(), b[1].get<double>(), b[2].get<double>(), b[3].get<double>()};
    const Tensor crop = g::crop_square(h.scene, int(h.box.x0), int(h.box.y0), int(h.box.width()));
    const nemo::DecodedMaps maps =
        m.decode(h.obj, std::vector<Tensor>{demo_image("templates/template_4.png"), crop});
    h.template_iou =
        mask_iou(maps.mask_full[0], nemo::load_image(kDemo + "/truth/template_4_amodal.png"));
    const auto truth = crop_truth(nemo::load_image(kDemo + "/truth/scene_amodal.png"), h.box,
                                  int(maps.mask_full.size(1)));
    h.scene_crop_iou = mask_iou(maps.mask_full[1], truth);
    return h;
}

}  // namespace

TEST_CASE("trained model: segmentation and detection of a held-out object", "[e2e]") {
    const auto m = nemo::Model::load(kWeights);
    const HeldOut h = held_out(m);
    SECTION("amodal mask of the held-back template") {
        INFO("amodal IoU " << h.template_iou);
        CHECK(h.template_iou >= kMinTemplateIou);
    }
    SECTION("amodal mask in the scene's box") {
        INFO("amodal IoU " << h.scene_crop_iou);
        CHECK(h.scene_crop_iou >= kMinSceneCropIou);
    }
    SECTION("detection in the whole scene") {
        const auto decode = [&](const std::vector<Tensor>& crops) {
            const nemo::DecodedMaps maps = m.decode(h.obj, crops);
            std::vector<g::DecodedMaps> out;
            for (int64_t i = 0; i < int64_t(crops.size()); ++i)
                out.push_back({maps.pts3d[i], maps.conf[i], maps.mask[i], maps.mask_full[i]});
            return out;
        };
        const auto det = g::detect(h.scene, decode);
        const nlohmann::json meta = read_json(kDemo + "/scene.json");
        const auto& ob = meta["object_bbox"];
        const g::Box truth{ob[0].get<double>(), ob[1].get<double>(), ob[2].get<double>(),
                           ob[3].get<double>()};
        double best = 0;
        for (const auto& in : det.instances) best = std::max(best, box_iou(in.box, truth));
        INFO(det.instances.size() << " instances, best box IoU " << best);
        CHECK(best >= kMinBoxIou);
    }
}

// --precision bf16 on the bundled model (docs/performance.md, "bf16"): the binary masks of
// the 5 demo images, decoded against one f32 NeMO, agree with f32's on >= 99.5 % of the
// pixels (issue 18's target). Measured here with bf16 dot products (avx512bf16): 99.90 %
// modal and 99.96 % amodal, a 5x margin on the disagreeing pixels (0.10 % vs 0.5 %); on
// ISAs without them only the weights are rounded: 99.96 % and 99.96 % (NEMO_ISA=avx512,
// generic).
TEST_CASE("trained model: bf16 precision keeps the masks", "[e2e][bf16]") {
    const auto f32 = nemo::Model::load(kWeights);
    nemo::LoadOptions opt;
    opt.precision = nemo::kernels::Precision::bf16;
    const auto bf16 = nemo::Model::load(kWeights, opt);
    std::vector<Tensor> images, templates;
    for (int i = 0; i < 5; ++i)
        images.push_back(nemo::image_to_tensor(
            nemo::load_image(kDemo + "/templates/template_" + std::to_string(i) + ".png")));
    templates.assign(images.begin(), images.begin() + 4);
    images.push_back(nemo::image_to_tensor(nemo::load_image(kDemo + "/scene.png")));
    const nemo::NemoObject obj = f32.encode(templates, 1500, 0);
    const nemo::DecodedMaps a = f32.decode(obj, images), b = bf16.decode(obj, images);
    for (const auto& [name, x, y] : {std::tuple{"mask", &a.mask, &b.mask},
                                     std::tuple{"mask_full", &a.mask_full, &b.mask_full}}) {
        const double frac = golden::mask_agreement(*x, *y);
        INFO(name << ": " << 100 * frac << " % of pixels agree");
        CHECK(frac >= 0.995);
    }
}

// --precision int8 on the bundled model, encode and decode (docs/performance.md, "int8"):
// the held-out amodal IoUs stay within 0.02 of f32's (issue 38's target). Measured: template_4
// 0.9492 in both, the scene crop 0.8421 f32 / 0.8427 int8 (the int8 sums are the same on
// every ISA; the products int8 leaves in floats are bf16 where the CPU has bf16 dot products).
TEST_CASE("trained model: int8 keeps the held-out amodal IoU", "[e2e][int8]") {
    nemo::LoadOptions opt;
    opt.precision = nemo::kernels::Precision::int8;
    const HeldOut f32 = held_out(nemo::Model::load(kWeights)),
                  int8 = held_out(nemo::Model::load(kWeights, opt));
    INFO("template_4 amodal IoU f32 " << f32.template_iou << ", int8 " << int8.template_iou);
    INFO("scene crop amodal IoU f32 " << f32.scene_crop_iou << ", int8 " << int8.scene_crop_iou);
    CHECK(int8.template_iou >= f32.template_iou - 0.02);
    CHECK(int8.scene_crop_iou >= f32.scene_crop_iou - 0.02);
}
