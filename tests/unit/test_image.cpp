// core/image: decoding (PNG, JPEG, BMP), RGB conversion, the float tensor, PNG writing,
// and the errors for files that are missing, not images, damaged or absurdly large.
#include <unistd.h>

#include <catch2/catch.hpp>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <set>

// The encoders come from the stb implementation compiled into libnemo (core/image.cpp).
#include <stb/stb_image_write.h>

#include "core/error.hpp"
#include "core/image.hpp"
#include "tests/unit/test_util.hpp"

namespace fs = std::filesystem;
using nemo::RgbImage;

using test_util::error_of;

namespace {

struct TempDir {
    fs::path dir;
    TempDir() {
        static int counter = 0;
        dir = fs::path(NEMO_BUILD_DIR) /
              ("tmp-test_image-" + std::to_string(::getpid()) + "-" + std::to_string(counter++));
        fs::remove_all(dir);
        fs::create_directories(dir);
    }
    ~TempDir() {
        std::error_code ec;
        fs::remove_all(dir, ec);
    }
    std::string operator/(const std::string& name) const { return (dir / name).string(); }
};

std::vector<uint8_t> read_bytes(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void write_bytes(const std::string& path, const std::vector<uint8_t>& bytes) {
    std::ofstream out(path, std::ios::binary);
    out.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}

void append_to(void* ctx, void* data, int n) {
    auto* out = static_cast<std::vector<uint8_t>*>(ctx);
    out->insert(out->end(), static_cast<uint8_t*>(data), static_cast<uint8_t*>(data) + n);
}

// Smooth colours (JPEG keeps them close) with a per-pixel pattern (catches transposes).
std::vector<uint8_t> pattern(int w, int h, int channels) {
    std::vector<uint8_t> px(size_t(w) * h * channels);
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            for (int c = 0; c < channels; ++c)
                px[(size_t(y) * w + x) * channels + c] = uint8_t((x * 5 + y * 3 + c * 60) % 256);
    return px;
}

// A PNG signature and IHDR chunk declaring w x h RGB (the CRC is not checked by stb).
std::vector<uint8_t> png_header(uint32_t w, uint32_t h) {
    std::vector<uint8_t> b = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n', 0, 0, 0, 13,
                              'I', 'H', 'D', 'R'};
    for (uint32_t v : {w, h})
        for (int s = 24; s >= 0; s -= 8) b.push_back(uint8_t(v >> s));
    for (uint8_t v : {8, 2, 0, 0, 0, 0, 0, 0, 0}) b.push_back(v);  // depth, RGB, ..., CRC
    return b;
}

}  // namespace

TEST_CASE("image: PNG round trip is exact, grey and alpha become RGB", "[core]") {
    TempDir tmp;
    const int w = 37, h = 23;  // odd sizes: no row padding assumptions
    const std::vector<uint8_t> rgb = pattern(w, h, 3);
    nemo::write_png(tmp / "rgb.png", w, h, 3, rgb.data());
    const RgbImage a = nemo::load_image(tmp / "rgb.png");
    REQUIRE(a.width == w);
    REQUIRE(a.height == h);
    REQUIRE(a.pixels == rgb);

    const std::vector<uint8_t> grey = pattern(w, h, 1), rgba = pattern(w, h, 4);
    nemo::write_png(tmp / "grey.png", w, h, 1, grey.data());
    nemo::write_png(tmp / "rgba.png", w, h, 4, rgba.data());
    const RgbImage g = nemo::load_image(tmp / "grey.png"), c = nemo::load_image(tmp / "rgba.png");
    for (size_t i = 0; i < size_t(w) * h; ++i)
        for (int k = 0; k < 3; ++k) {
            REQUIRE(g.pixels[3 * i + k] == grey[i]);
            REQUIRE(c.pixels[3 * i + k] == rgba[4 * i + k]);
        }
    // Nothing but the images: the writer's temporary files are gone.
    std::set<std::string> files;
    for (const auto& e : fs::directory_iterator(tmp.dir)) files.insert(e.path().filename());
    REQUIRE(files == std::set<std::string>{"grey.png", "rgb.png", "rgba.png"});
}

TEST_CASE("image: JPEG and BMP decode", "[core]") {
    TempDir tmp;
    const int w = 48, h = 32;
    const std::vector<uint8_t> rgb = pattern(w, h, 3);
    std::vector<uint8_t> jpg, bmp;
    REQUIRE(stbi_write_jpg_to_func(append_to, &jpg, w, h, 3, rgb.data(), 95));
    REQUIRE(stbi_write_bmp_to_func(append_to, &bmp, w, h, 3, rgb.data()));
    write_bytes(tmp / "a.jpg", jpg);
    const RgbImage j = nemo::load_image(tmp / "a.jpg");
    REQUIRE(j.width == w);
    REQUIRE(j.height == h);
    double err = 0;
    for (size_t i = 0; i < rgb.size(); ++i) err += std::abs(int(j.pixels[i]) - int(rgb[i]));
    REQUIRE(err / double(rgb.size()) < 4.0);  // lossy, but close on average
    const RgbImage b = nemo::decode_image(bmp, "mem.bmp");
    REQUIRE(b.pixels == rgb);
}

TEST_CASE("image: float tensor is [H, W, 3] in [0, 1]", "[core]") {
    RgbImage img{3, 2, pattern(3, 2, 3)};
    img.pixels[0] = 255;
    img.pixels[1] = 0;
    const nemo::Tensor t = nemo::image_to_tensor(img);
    REQUIRE(t.shape() == std::vector<int64_t>{2, 3, 3});
    for (size_t i = 0; i < img.pixels.size(); ++i)
        REQUIRE(t.data()[i] == Approx(img.pixels[i] / 255.0).epsilon(1e-7));
    REQUIRE(t.data()[0] == 1.0f);
    REQUIRE(t.data()[1] == 0.0f);
    img.pixels.pop_back();
    REQUIRE_THROWS_AS(nemo::image_to_tensor(img), nemo::Error);
    REQUIRE_THROWS_AS(nemo::image_to_tensor(RgbImage{}), nemo::Error);
}

TEST_CASE("image: bad files give a clear error naming the file", "[core]") {
    TempDir tmp;
    const std::vector<uint8_t> rgb = pattern(64, 64, 3);
    std::mt19937 rng(3);
    std::vector<uint8_t> noisy = rgb;
    for (uint8_t& v : noisy) v = uint8_t(rng());  // incompressible: truncation hits data
    nemo::write_png(tmp / "full.png", 64, 64, 3, noisy.data());
    std::vector<uint8_t> png = read_bytes(tmp / "full.png");
    png.resize(png.size() / 2);
    write_bytes(tmp / "half.png", png);
    write_bytes(tmp / "text.png", {'h', 'e', 'l', 'l', 'o', ' ', 'w', 'o', 'r', 'l', 'd', '\n'});
    write_bytes(tmp / "empty.png", {});
    write_bytes(tmp / "wide.png", png_header(100000, 1));
    write_bytes(tmp / "bomb.png", png_header(12000, 12000));  // each side fine, 144 MPix
    write_bytes(tmp / "zero.png", png_header(0, 10));

    const std::pair<std::string, std::string> cases[] = {
        {"missing.png", "cannot open"},
        {"half.png", "corrupt PNG (chunk IDAT declares"},  // the cut chunk runs past the end
        {"text.png", "not a readable image"},
        {"empty.png", "empty"},
        {"wide.png", "exceeds the limit"},
        {"bomb.png", "exceeds the limit"},
        {"zero.png", "image"},
        {"", "not a regular file"},  // the directory itself
    };
    for (const auto& [name, phrase] : cases) {
        const std::string path = tmp / name;
        const std::string msg = error_of([&] { nemo::load_image(path); });
        INFO(name << ": " << msg);
        REQUIRE_THAT(msg, Catch::Contains(path) && Catch::Contains(phrase));
    }
}

TEST_CASE("image: write_png errors leave nothing behind", "[core]") {
    TempDir tmp;
    const std::vector<uint8_t> px = pattern(4, 4, 3);
    const std::string bad = tmp / "no/dir/x.png";
    REQUIRE_THAT(error_of([&] { nemo::write_png(bad, 4, 4, 3, px.data()); }),
                 Catch::Contains(bad) && Catch::Contains("No such file"));
    REQUIRE_THROWS_AS(nemo::write_png(tmp / "x.png", 0, 4, 3, px.data()), nemo::Error);
    REQUIRE_THROWS_AS(nemo::write_png(tmp / "x.png", 4, 4, 5, px.data()), nemo::Error);
    REQUIRE(fs::is_empty(tmp.dir));
}

TEST_CASE("image: fuzzer findings and unsupported formats are errors, seeds decode", "[core]") {
    // Inputs that once crashed the decoder (tests/fuzz/regressions/image), each an error now.
    const fs::path regressions = fs::path(NEMO_TESTS_DIR) / "fuzz/regressions/image";
    int n = 0;
    for (const auto& e : fs::directory_iterator(regressions)) {
        INFO(e.path());
        REQUIRE_THAT(error_of([&] { nemo::load_image(e.path()); }),
                     Catch::Contains(e.path().filename().string()));
        ++n;
    }
    REQUIRE(n > 0);
    // GIF is left out on purpose (stb's GIF decoder is not memory-safe).
    const std::vector<uint8_t> gif = {'G', 'I', 'F', '8', '9', 'a', 1, 0, 1, 0, 0, 0, 0, ';'};
    REQUIRE_THAT(error_of([&] { nemo::decode_image(gif, "a.gif"); }),
                 Catch::Contains("a.gif") && Catch::Contains("not a readable image"));
    // Every committed seed image (PNG, JPEG incl. progressive, BMP) decodes to 8 x 6.
    for (const auto& e : fs::directory_iterator(fs::path(NEMO_TESTS_DIR) / "fuzz/corpus/image")) {
        INFO(e.path());
        const RgbImage img = nemo::load_image(e.path());
        REQUIRE(img.width == 8);
        REQUIRE(img.height == 6);
    }
}

TEST_CASE("image: empty IDAT chunks are dropped, the image is unchanged", "[core]") {
    TempDir tmp;
    const std::vector<uint8_t> rgb = pattern(5, 4, 3);
    nemo::write_png(tmp / "a.png", 5, 4, 3, rgb.data());
    std::vector<uint8_t> png = read_bytes(tmp / "a.png");
    // Insert an empty IDAT chunk (length 0, type, any CRC) right after IHDR (8 + 25 bytes).
    const std::vector<uint8_t> empty = {0, 0, 0, 0, 'I', 'D', 'A', 'T', 0x35, 0xaf, 0x06, 0x1e};
    png.insert(png.begin() + 33, empty.begin(), empty.end());
    const RgbImage img = nemo::decode_image(png, "empty-idat.png");
    REQUIRE(img.width == 5);
    REQUIRE(img.pixels == rgb);
}
