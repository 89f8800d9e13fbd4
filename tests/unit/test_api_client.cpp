// The API's helpers for client programs (nemo_image_crop, nemo_model_view,
// nemo_points_save_ply, nemo_rotation_check), against what they promise, computed here.
#include <catch2/catch.hpp>

#include <filesystem>
#include <fstream>
#include <nemo/nemo.hpp>

#include "test_util.hpp"

namespace fs = std::filesystem;
using namespace nemo::api;

TEST_CASE("api client: a box cut in float is the image's pixels, black outside", "[api]") {
    const int64_t H = 7, W = 11;
    const std::vector<float> px = test_util::randn(size_t(H * W * 3), 5);
    const Image im{px.data(), H, W};
    for (const auto& [x0, y0, side] : {std::array<int64_t, 3>{2, 1, 5}, {-3, -2, 6}, {8, 5, 9}, {20, 0, 3}}) {
        const std::vector<float> c = crop_image(im, x0, y0, side);
        REQUIRE(c.size() == size_t(side * side * 3));
        for (int64_t y = 0; y < side; ++y)
            for (int64_t x = 0; x < side; ++x)
                for (int k = 0; k < 3; ++k) {
                    const int64_t sx = x0 + x, sy = y0 + y;
                    const bool in = sx >= 0 && sy >= 0 && sx < W && sy < H;
                    CHECK(c[size_t((y * side + x) * 3 + k)] == (in ? px[size_t((sy * W + sx) * 3 + k)] : 0.f));
                }
    }
    CHECK_THROWS_WITH(crop_image(im, 0, 0, 0), Catch::Contains("side 0"));
}

TEST_CASE("api client: the model's view of an S x S image is the image; of others S x S", "[api]") {
    const Model m = Model::load(std::string(NEMO_TESTS_DIR) + "/../weights/default/model.safetensors");
    const int64_t S = m.info().image_size;
    const std::vector<float> px = test_util::randn(size_t(S * S * 3), 6, 0.5f, 0.2f);
    CHECK(model_view(m, {px.data(), S, S}) == px);
    const std::vector<float> wide = test_util::randn(size_t(S * 2 * S * 3), 7, 0.5f, 0.2f);
    const std::vector<float> v = model_view(m, {wide.data(), S, 2 * S});
    REQUIRE(v.size() == size_t(S * S * 3));
    // The shorter side is S already: the centre columns, unchanged.
    for (int64_t y = 0; y < S; ++y)
        for (int64_t x = 0; x < S; ++x)
            CHECK(v[size_t((y * S + x) * 3)] == wide[size_t((y * 2 * S + x + S / 2) * 3)]);
}

TEST_CASE("api client: PLY clouds and the rotation check", "[api]") {
    const fs::path p = fs::path(NEMO_BUILD_DIR) / ("test_api_client." + std::to_string(::getpid()) + ".ply");
    const std::vector<float> xyz = {0, 1, 2, 3, 4, 5};
    const std::vector<uint8_t> rgb = {10, 20, 30, 40, 50, 60};
    save_ply(p.string(), xyz, rgb, true);
    std::ifstream in(p);
    const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    CHECK_THAT(text, Catch::StartsWith("ply\nformat ascii 1.0\n") && Catch::Contains("element vertex 2") &&
                         Catch::Contains("3 4 5 40 50 60"));
    fs::remove(p);
    CHECK_THROWS_WITH(save_ply(p.string(), xyz, {rgb.data(), 3}), Catch::Contains("3 values per point"));
    CHECK_NOTHROW(check_rotation({0, -1, 0, 1, 0, 0, 0, 0, 1}, "R"));
    CHECK_THROWS_WITH(check_rotation({1, 0, 0, 0, 1, 0, 0, 0, -1}, "--anchor-pose: R"),
                      Catch::StartsWith("--anchor-pose: R is not a rotation"));
    CHECK_THROWS_WITH(check_rotation({2, 0, 0, 0, 1, 0, 0, 0, 1}, "R"), Catch::Contains("not a rotation"));
}
