// nemo::Stream: frames decoded one call at a time against NeMOs whose K/V were projected
// once give the same maps as per-image Model::decode calls.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "test_util.hpp"
#include "weights/safetensors.hpp"

using nemo::Tensor;

namespace {

std::string golden_file(const std::string& file) {
    return std::string(NEMO_TESTS_DIR) + "/golden/postnorm_posenc/" + file;
}

// A frame [h, w, 3] of random values in [0, 1].
Tensor random_frame(int64_t h, int64_t w, uint32_t seed) {
    Tensor t = Tensor::empty({h, w, 3});
    const auto v = test_util::randn(size_t(t.numel()), seed, 0.5f, 0.25f);
    for (int64_t i = 0; i < t.numel(); ++i) t.data()[i] = std::clamp(v[size_t(i)], 0.0f, 1.0f);
    return t;
}

// Largest |a - b| over row `ra` of `a` and row `rb` of `b`, every map.
float max_row_diff(const nemo::DecodedMaps& a, int64_t ra, const nemo::DecodedMaps& b, int64_t rb) {
    float worst = 0;
    const Tensor nemo::DecodedMaps::*maps[] = {
        &nemo::DecodedMaps::pts3d, &nemo::DecodedMaps::conf, &nemo::DecodedMaps::depth_scaled,
        &nemo::DecodedMaps::depth_scaled_conf, &nemo::DecodedMaps::mask, &nemo::DecodedMaps::mask_full};
    for (auto m : maps) {
        const Tensor x = (a.*m)[ra], y = (b.*m)[rb];
        REQUIRE(x.shape() == y.shape());
        for (int64_t i = 0; i < x.numel(); ++i)
            worst = std::max(worst, std::abs(x.data()[i] - y.data()[i]));
    }
    return worst;
}

}  // namespace

TEST_CASE("stream: frame by frame equals per-image decodes", "[stream]") {
    const nemo::Model model = nemo::Model::load(golden_file("model.safetensors"));
    const auto inputs = nemo::weights::SafeTensorsFile::open(golden_file("inputs.safetensors"));
    const Tensor templates = inputs.load("template_images");
    std::vector<Tensor> t;
    for (int64_t i = 0; i < templates.size(0); ++i) t.push_back(templates[i].clone());
    const std::vector<nemo::NemoObject> nemos = {model.encode(t, 97, 1), model.encode(t, 64, 2),
                                                 model.encode({&t.back(), 1}, 80, 3)};
    const nemo::Stream stream(model, nemos);
    REQUIRE(stream.size() == 3);

    for (int f = 0; f < 3; ++f) {
        INFO("frame " << f);
        const Tensor frame = random_frame(40 + 8 * f, 56 - 4 * f, uint32_t(10 + f));
        // One crop against every NeMO.
        const nemo::DecodedMaps all = stream.decode({&frame, 1});
        REQUIRE(all.pts3d.size(0) == 3);
        for (int64_t k = 0; k < 3; ++k)
            CHECK(max_row_diff(all, k, model.decode(nemos[size_t(k)], {&frame, 1}), 0) <= 1e-6f);
        // One crop per NeMO.
        const std::vector<Tensor> crops = {frame, random_frame(32, 32, uint32_t(20 + f)),
                                           random_frame(50, 30, uint32_t(30 + f))};
        const int64_t own[] = {0, 1, 2};
        const nemo::DecodedMaps each = stream.decode(crops, {.nemo_of = own});
        for (int64_t k = 0; k < 3; ++k)
            CHECK(max_row_diff(each, k, model.decode(nemos[size_t(k)], {&crops[size_t(k)], 1}), 0) <=
                  1e-6f);
        // Some NeMOs only, each with its crop, in any order.
        const std::vector<Tensor> two = {crops[2], crops[0]};
        const int64_t which[] = {2, 0};
        const nemo::DecodedMaps some = stream.decode(two, {.nemo_of = which});
        CHECK(max_row_diff(some, 0, model.decode(nemos[2], {&two[0], 1}), 0) <= 1e-6f);
        CHECK(max_row_diff(some, 1, model.decode(nemos[0], {&two[1], 1}), 0) <= 1e-6f);
        // Several crops against one NeMO (detection windows).
        const int64_t ones[] = {1, 1, 1};
        const nemo::DecodedMaps with = stream.decode(crops, {.nemo_of = ones});
        const nemo::DecodedMaps ref = model.decode(nemos[1], crops);
        for (int64_t i = 0; i < 3; ++i) CHECK(max_row_diff(with, i, ref, i) <= 1e-6f);
        // Every crop against every NeMO: row k * 3 + i, as Model::decode of all of them.
        const nemo::DecodedMaps grid = stream.decode(crops);
        const nemo::DecodedMaps direct = model.decode(nemos, crops);
        REQUIRE(grid.pts3d.size(0) == 9);
        for (int64_t r = 0; r < 9; ++r) CHECK(max_row_diff(grid, r, direct, r) == 0);
    }
}

TEST_CASE("stream: wrong inputs are clear errors", "[stream]") {
    const nemo::Model model = nemo::Model::load(golden_file("model.safetensors"));
    const Tensor frame = random_frame(32, 32, 1);
    const nemo::NemoObject obj = model.encode({&frame, 1}, 16, 0);
    CHECK(test_util::error_of([&] { nemo::Stream(model, {}); }).find("no NeMO") != std::string::npos);
    nemo::NemoObject other = obj;
    other.model_fingerprint = "0000";
    CHECK(test_util::error_of([&] { nemo::Stream(model, {other}); })
              .find("encoded with other weights") != std::string::npos);
    CHECK(nemo::Stream(model, {other}, /*force=*/true).size() == 1);
    const nemo::Stream s(model, {obj, obj});
    const std::vector<Tensor> three(3, frame);
    const int64_t two[] = {0, 1};
    CHECK(test_util::error_of([&] { s.decode(three, {.nemo_of = two}); }).find("3 queries for 2 NeMO indices") !=
          std::string::npos);
    const int64_t past[] = {0, 2, 1};
    CHECK(test_util::error_of([&] { s.decode(three, {.nemo_of = past}); }).find("NeMO index 2 of query 1 out of range") !=
          std::string::npos);
    CHECK(test_util::error_of([&] { s.decode(three, {.force = true}); }).find("force is given when the stream is made") !=
          std::string::npos);
}
