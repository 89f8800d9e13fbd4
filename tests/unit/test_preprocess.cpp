// Image preprocessing (reference-model.md section 2): sizes, crop offsets with Python's
// rounding, the pass-through of an S x S input, and the resize on inputs whose exact
// result is known (a ramp under an integer downscale, away from the borders).
#include <catch2/catch.hpp>

#include <cmath>

#include "core/error.hpp"
#include "nets/preprocess.hpp"

using nemo::Tensor;

namespace {

const float kMean[3] = {0.485f, 0.456f, 0.406f};
const float kStd[3] = {0.229f, 0.224f, 0.225f};

Tensor random_image(int64_t h, int64_t w, unsigned seed) {
    Tensor t = Tensor::empty({h, w, 3});
    unsigned s = seed;
    for (float& v : t.values()) {
        s = s * 1664525u + 1013904223u;
        v = float(s >> 8) / float(1 << 24);
    }
    return t;
}

}  // namespace

TEST_CASE("preprocess: resized size follows torchvision (shorter side, floor)", "[preprocess]") {
    using P = std::pair<int64_t, int64_t>;
    CHECK(nemo::resized_size(480, 640, 224) == P{224, 298});  // 298.67
    CHECK(nemo::resized_size(640, 480, 224) == P{298, 224});
    CHECK(nemo::resized_size(100, 130, 42) == P{42, 54});    // 54.6
    CHECK(nemo::resized_size(70, 77, 56) == P{56, 61});      // 61.6
    CHECK(nemo::resized_size(224, 224, 224) == P{224, 224});
    CHECK_THROWS_AS(nemo::resized_size(0, 5, 224), nemo::Error);
}

TEST_CASE("preprocess: centre crop offsets round halves to even", "[preprocess]") {
    CHECK(nemo::center_crop_offset(224, 224) == 0);
    CHECK(nemo::center_crop_offset(225, 224) == 0);  // 0.5 -> 0
    CHECK(nemo::center_crop_offset(227, 224) == 2);  // 1.5 -> 2
    CHECK(nemo::center_crop_offset(229, 224) == 2);  // 2.5 -> 2
    CHECK(nemo::center_crop_offset(231, 224) == 4);  // 3.5 -> 4
    CHECK(nemo::center_crop_offset(228, 224) == 2);
    CHECK_THROWS_AS(nemo::center_crop_offset(223, 224), nemo::Error);
}

TEST_CASE("preprocess: an S x S input is only normalized", "[preprocess]") {
    const int64_t S = 21;
    const Tensor img = random_image(S, S, 7);
    const Tensor out = nemo::preprocess_image(img, S);
    REQUIRE(out.shape() == std::vector<int64_t>{S, S, 3});
    for (int64_t i = 0; i < S * S; ++i)
        for (int c = 0; c < 3; ++c)
            REQUIRE(out.data()[i * 3 + c] == (img.data()[i * 3 + c] - kMean[c]) / kStd[c]);
}

TEST_CASE("preprocess: shorter side already S crops without resampling", "[preprocess]") {
    const int64_t S = 16;
    for (auto [h, w, top, left] : {std::array<int64_t, 4>{S, S + 5, 0, 2},  // 2.5 -> 2
                                   std::array<int64_t, 4>{S + 7, S, 4, 0},  // 3.5 -> 4
                                   std::array<int64_t, 4>{S + 3, S, 2, 0}}) {
        const Tensor img = random_image(h, w, unsigned(h * 31 + w));
        const Tensor out = nemo::preprocess_image(img, S);
        for (int64_t y = 0; y < S; ++y)
            for (int64_t x = 0; x < S; ++x)
                for (int c = 0; c < 3; ++c) {
                    const float v = img.data()[((y + top) * w + x + left) * 3 + c];
                    REQUIRE(out.data()[(y * S + x) * 3 + c] == (v - kMean[c]) / kStd[c]);
                }
    }
}

TEST_CASE("preprocess: 2x downscale reproduces a ramp away from the borders", "[preprocess]") {
    // [40, 60] -> resized [20, 30] (factor 2 on both axes) -> crop columns [5, 25).
    // At factor 2 the antialiased cubic taps are symmetric around each output centre, so
    // a linear ramp maps to its value at the centre (2X + 0.5) wherever the taps (4 input
    // pixels each side) stay inside the image; the vertical axis is constant.
    const int64_t S = 20, h = 40, w = 60;
    Tensor img = Tensor::empty({h, w, 3});
    for (int64_t y = 0; y < h; ++y)
        for (int64_t j = 0; j < w; ++j)
            for (int c = 0; c < 3; ++c)
                img.data()[(y * w + j) * 3 + c] = float(j) / float(w) + 0.1f * float(c);
    const Tensor out = nemo::preprocess_image(img, S);
    REQUIRE(out.shape() == std::vector<int64_t>{S, S, 3});
    for (int64_t y = 0; y < S; ++y)
        for (int64_t x = 0; x < S; ++x)
            for (int c = 0; c < 3; ++c) {
                const double X = double(x + 5);
                const double v = (2.0 * X + 0.5) / double(w) + 0.1 * c;
                const double want = (v - kMean[c]) / kStd[c];
                REQUIRE(std::abs(out.data()[(y * S + x) * 3 + c] - want) < 1e-5);
            }
}

TEST_CASE("preprocess: batches and rejects bad shapes", "[preprocess]") {
    const Tensor a = random_image(30, 40, 1), b = random_image(25, 25, 2);
    const Tensor both = nemo::preprocess_images(std::vector<Tensor>{a, b}, 25);
    REQUIRE(both.shape() == std::vector<int64_t>{2, 25, 25, 3});
    const Tensor one = nemo::preprocess_image(a, 25);
    for (int64_t i = 0; i < one.numel(); ++i) REQUIRE(both[0].data()[i] == one.data()[i]);
    CHECK_THROWS_AS(nemo::preprocess_image(Tensor({4, 4, 4}), 4), nemo::Error);
    CHECK_THROWS_AS(nemo::preprocess_images(std::vector<Tensor>{}, 4), nemo::Error);
}

TEST_CASE("preprocess: file, frame and box inputs cut where the official loaders cut", "[preprocess]") {
    // What each source cuts, checked by its pixels: a 1:1 "resize" passes the cut unchanged.
    nemo::RgbImage img{7, 4, std::vector<uint8_t>(7 * 4 * 3)};
    for (size_t i = 0; i < img.pixels.size(); ++i) img.pixels[i] = uint8_t(i * 7 + 1);
    const auto at = [&](const nemo::RgbImage& m, int x, int y, int c) { return m.pixels[size_t((y * m.width + x) * 3 + c)]; };
    // The whole image, stretched: a same-size resize is the image itself.
    REQUIRE(nemo::resize_pil(img, 7, 4).pixels == img.pixels);
    REQUIRE(nemo::file_input(img, 3).width == 3);
    REQUIRE(nemo::file_input(img, 3).pixels == nemo::resize_pil(img, 3, 3).pixels);
    // A frame's centre square: offsets (7 - 4) // 2 = 1 and 0 (the model's crop would round 1.5 to 2).
    const nemo::RgbImage f = nemo::frame_input(img, 4);
    REQUIRE(f.width == 4);
    for (int y = 0; y < 4; ++y)
        for (int x = 0; x < 4; ++x)
            for (int c = 0; c < 3; ++c) REQUIRE(at(f, x, y, c) == at(img, x + 1, y, c));
    // A box partly outside: black there, the image inside.
    const nemo::RgbImage b = nemo::box_input(img, 5, -1, 3, 3);
    for (int y = 0; y < 3; ++y)
        for (int x = 0; x < 3; ++x)
            for (int c = 0; c < 3; ++c)
                REQUIRE(at(b, x, y, c) == (x + 5 < 7 && y >= 1 ? at(img, x + 5, y - 1, c) : 0));
    REQUIRE(nemo::box_input(img, 100, 100, 2, 2).pixels == std::vector<uint8_t>(12, 0));
    CHECK_THROWS_AS(nemo::box_input(img, 0, 0, 0, 2), nemo::Error);
    CHECK_THROWS_AS(nemo::resize_pil(img, 0, 2), nemo::Error);
    CHECK_THROWS_AS(nemo::resize_pil(nemo::RgbImage{}, 2, 2), nemo::Error);
}
