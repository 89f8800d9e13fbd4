// Resampling against direct (non-separable) double-precision formulas on random odd sizes,
// and against torch 1.13 outputs stored in tests/unit/data/resample_cases.json (made by
// tests/unit/data/make_resample_cases.py).
#include <catch2/catch.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <functional>
#include <random>
#include <vector>

#include <nlohmann/json.hpp>

#include "kernels/dispatch.hpp"
#include "kernels/resample.hpp"
#include "tests/unit/test_util.hpp"

using namespace nemo::kernels;

using test_util::randn;

namespace {

// Per-axis weights: w[o][i] for output o and input i (dense, double).
using Weights = std::vector<std::vector<double>>;

Weights linear_align_corners(int64_t in, int64_t out) {
    Weights m(size_t(out), std::vector<double>(size_t(in), 0.0));
    for (int64_t o = 0; o < out; ++o) {
        const double s = out > 1 ? double(o) * double(in - 1) / double(out - 1) : 0.0;
        const int64_t i0 = std::min<int64_t>(int64_t(s), in - 1), i1 = std::min(i0 + 1, in - 1);
        m[size_t(o)][size_t(i0)] += 1.0 - (s - double(i0));
        m[size_t(o)][size_t(i1)] += s - double(i0);
    }
    return m;
}

double cubic(double x, double a) {
    x = std::fabs(x);
    if (x < 1) return ((a + 2) * x - (a + 3)) * x * x + 1;
    if (x < 2) return a * (((x - 5) * x + 8) * x - 4);
    return 0;
}

Weights cubic_scale(int64_t in, int64_t out, double scale) {
    Weights m(size_t(out), std::vector<double>(size_t(in), 0.0));
    for (int64_t o = 0; o < out; ++o) {
        const double s = (double(o) + 0.5) / scale - 0.5, f = std::floor(s);
        for (int j = -1; j <= 2; ++j) {
            const int64_t i = std::clamp<int64_t>(int64_t(f) + j, 0, in - 1);
            m[size_t(o)][size_t(i)] += cubic(s - (f + j), -0.75);
        }
    }
    return m;
}

Weights cubic_antialias(int64_t in, int64_t out) {
    Weights m(size_t(out), std::vector<double>(size_t(in), 0.0));
    const double scale = double(in) / double(out), stretch = std::max(scale, 1.0);
    for (int64_t o = 0; o < out; ++o) {
        const double center = (double(o) + 0.5) * scale;  // in input pixel units
        double total = 0;
        for (int64_t i = 0; i < in; ++i) {
            const double w = cubic((double(i) + 0.5 - center) / stretch, -0.5);
            m[size_t(o)][size_t(i)] = w;
            total += w;
        }
        for (auto& w : m[size_t(o)]) w /= total;
    }
    return m;
}

// y[oy, ox, c] = sum_iy sum_ix wh[oy][iy] ww[ox][ix] x[iy, ix, c], in double.
std::vector<double> apply2d(const std::vector<float>& x, int64_t h, int64_t w, int64_t c,
                            const Weights& wh, const Weights& ww) {
    const int64_t oh = int64_t(wh.size()), ow = int64_t(ww.size());
    std::vector<double> y(size_t(oh * ow * c), 0.0);
    for (int64_t oy = 0; oy < oh; ++oy)
        for (int64_t ox = 0; ox < ow; ++ox)
            for (int64_t iy = 0; iy < h; ++iy)
                for (int64_t ix = 0; ix < w; ++ix) {
                    const double k = wh[size_t(oy)][size_t(iy)] * ww[size_t(ox)][size_t(ix)];
                    if (k == 0) continue;
                    for (int64_t ch = 0; ch < c; ++ch)
                        y[size_t((oy * ow + ox) * c + ch)] += k * x[size_t((iy * w + ix) * c + ch)];
                }
    return y;
}

template <class Ref>
void require_close(const std::vector<float>& y, const Ref& ref, double tol, const std::string& what) {
    REQUIRE(y.size() == ref.size());
    double worst = 0;
    for (size_t i = 0; i < y.size(); ++i)
        worst = std::max(worst, std::fabs(double(y[i]) - double(ref[i])) /
                                    std::max(1.0, std::fabs(double(ref[i]))));
    INFO(what << ": worst relative error " << worst << ", bound " << tol);
    REQUIRE(worst <= tol);
}

struct Size {
    int64_t h, w, c;
};
const Size kSizes[] = {{1, 1, 1}, {5, 7, 3}, {9, 4, 17}, {13, 11, 2}};

}  // namespace

TEST_CASE("upsample_bilinear2x_align_corners matches double precision", "[resample]") {
    uint32_t seed = 1;
    const Isa active = active_isa();
    for (const Size& s : kSizes) {
        const auto x = randn(size_t(s.h * s.w * s.c), seed++);
        const auto ref = apply2d(x, s.h, s.w, s.c, linear_align_corners(s.h, 2 * s.h),
                                 linear_align_corners(s.w, 2 * s.w));
        for (Isa isa : available_isas()) {  // the passes' weighted sums are the ISA's
            set_isa(isa);
            std::vector<float> y(size_t(4 * s.h * s.w * s.c), NAN);
            upsample_bilinear2x_align_corners(x.data(), s.h, s.w, s.c, y.data());
            // float source coordinates (as torch) vs exact ones: a few ulps of the coordinate
            require_close(y, ref, 5e-6, std::string("bilinear on ") + isa_name(isa));
        }
    }
    set_isa(active);
}

TEST_CASE("upsample2x_tap_sum3x3 equals a 3x3 conv over the bilinear x2 upsample in double",
          "[resample]") {
    uint32_t seed = 50;
    const Isa active = active_isa();
    for (const Size& s : kSizes)
        for (const bool biases : {false, true}) {
            const int64_t h = s.h, w = s.w, c = s.c, ho = 2 * h, wo = 2 * w;
            const auto t = randn(size_t(h * w * 9 * c), seed++);
            const auto tap_bias = randn(size_t(9 * c), seed++, 0.0f, 2.0f);  // borders matter
            const auto bias = randn(size_t(c), seed++);
            const Weights wh = linear_align_corners(h, ho), ww = linear_align_corners(w, wo);
            std::vector<double> want(size_t(ho * wo * c), 0.0);
            for (size_t i = 0; i < want.size(); ++i) want[i] = biases ? bias[i % size_t(c)] : 0.0;
            for (int tap = 0; tap < 9; ++tap) {
                // Tap (ky, kx): its map plus its bias, upsampled, read at p + (ky - 1, kx - 1).
                std::vector<float> m(size_t(h * w * c));
                for (int64_t p = 0; p < h * w; ++p)
                    for (int64_t ch = 0; ch < c; ++ch)
                        m[size_t(p * c + ch)] = t[size_t((p * 9 + tap) * c + ch)] +
                                                (biases ? tap_bias[size_t(tap * c + ch)] : 0.0f);
                const auto up = apply2d(m, h, w, c, wh, ww);
                for (int64_t oy = 0; oy < ho; ++oy)
                    for (int64_t ox = 0; ox < wo; ++ox) {
                        const int64_t uy = oy + tap / 3 - 1, ux = ox + tap % 3 - 1;
                        if (uy < 0 || uy >= ho || ux < 0 || ux >= wo) continue;
                        for (int64_t ch = 0; ch < c; ++ch)
                            want[size_t((oy * wo + ox) * c + ch)] +=
                                up[size_t((uy * wo + ux) * c + ch)];
                    }
            }
            for (const Epilogue ep : {Epilogue::none, Epilogue::relu}) {
                std::vector<double> ref = want;
                if (ep == Epilogue::relu)
                    for (double& v : ref) v = std::max(v, 0.0);
                for (Isa isa : available_isas()) {
                    set_isa(isa);
                    std::vector<float> y(ref.size(), NAN);
                    upsample2x_tap_sum3x3(t.data(), h, w, c, biases ? tap_bias.data() : nullptr,
                                          biases ? bias.data() : nullptr, ep, y.data());
                    // Nine float interpolations and sums of values near 1 (tap biases near 2).
                    require_close(y, ref, 2e-6,
                                  std::string("tap sum on ") + isa_name(isa) + " " +
                                      std::to_string(h) + "x" + std::to_string(w) + "x" +
                                      std::to_string(c) + (biases ? " biases" : ""));
                }
            }
        }
    set_isa(active);
    float x = 0;
    REQUIRE_THROWS_AS(upsample2x_tap_sum3x3(&x, 0, 1, 1, nullptr, nullptr, Epilogue::none, &x),
                      nemo::Error);
    REQUIRE_THROWS_AS(upsample2x_tap_sum3x3(&x, 1, 1, 1, nullptr, nullptr, Epilogue::gelu, &x),
                      nemo::Error);
}

TEST_CASE("resize_bicubic_scale matches double precision", "[resample]") {
    uint32_t seed = 10;
    for (const Size& s : kSizes)
        for (double scale : {0.37, 1.0, 2.3, (4 + 0.1) / 37.0 * 9}) {
            const auto x = randn(size_t(s.h * s.w * s.c), seed++);
            const int64_t oh = std::max<int64_t>(1, int64_t(std::floor(double(s.h) * scale)));
            const int64_t ow = std::max<int64_t>(1, int64_t(std::floor(double(s.w) * scale * 1.3)));
            std::vector<float> y(size_t(oh * ow * s.c), NAN);
            resize_bicubic_scale(x.data(), s.h, s.w, s.c, scale, scale * 1.3, oh, ow, y.data());
            const auto ref = apply2d(x, s.h, s.w, s.c, cubic_scale(s.h, oh, scale),
                                     cubic_scale(s.w, ow, scale * 1.3));
            require_close(y, ref, 1e-5, "bicubic scale " + std::to_string(scale));
        }
}

TEST_CASE("resize_bicubic_antialias matches double precision (down and up)", "[resample]") {
    uint32_t seed = 50;
    for (const Size& s : {Size{45, 37, 3}, Size{7, 9, 2}, Size{16, 3, 1}})
        for (double f : {0.33, 0.62, 1.0, 1.7}) {
            const auto x = randn(size_t(s.h * s.w * s.c), seed++);
            const int64_t oh = std::max<int64_t>(1, int64_t(double(s.h) * f));
            const int64_t ow = std::max<int64_t>(1, int64_t(double(s.w) * f * 0.9));
            std::vector<float> y(size_t(oh * ow * s.c), NAN);
            resize_bicubic_antialias(x.data(), s.h, s.w, s.c, oh, ow, y.data());
            const auto ref = apply2d(x, s.h, s.w, s.c, cubic_antialias(s.h, oh),
                                     cubic_antialias(s.w, ow));
            require_close(y, ref, 3e-5, "bicubic antialias");
        }
}

TEST_CASE("resize_bicubic_pil matches double precision rounded per pass", "[resample]") {
    // Pillow's algorithm in double: the antialiased cubic weights, each pass rounded half up
    // and clamped to 8 bits. The 22-bit fixed-point weights move a value by less than 1e-3
    // of a level, so only values that close to a rounding edge may differ, by one level.
    // (Bit-exactness against Pillow itself: tests/image/test_pillow_path.py.)
    std::mt19937 rng(7);
    const auto round8 = [](double v) { return std::clamp(std::floor(v + 0.5), 0.0, 255.0); };
    int64_t values = 0, differ = 0;
    for (const auto [h, w, oh, ow] : {std::array<int64_t, 4>{1, 1, 3, 5}, {7, 5, 1, 1}, {13, 11, 5, 29},
                                      {31, 17, 31, 3}, {9, 23, 40, 23}, {50, 41, 7, 6}}) {
        std::vector<uint8_t> x(size_t(h * w * 3)), y(size_t(oh * ow * 3));
        for (auto& v : x) v = uint8_t(rng());
        resize_bicubic_pil(x.data(), h, w, 3, oh, ow, y.data());
        const Weights ww = cubic_antialias(w, ow), wh = cubic_antialias(h, oh);
        std::vector<double> t(size_t(h * ow * 3));  // the horizontal pass, unless ow == w
        for (int64_t r = 0; r < h; ++r)
            for (int64_t o = 0; o < ow; ++o)
                for (int64_t c = 0; c < 3; ++c) {
                    double v = 0;
                    for (int64_t i = 0; i < w; ++i) v += ww[size_t(o)][size_t(i)] * x[size_t((r * w + i) * 3 + c)];
                    t[size_t((r * ow + o) * 3 + c)] = ow == w ? x[size_t((r * w + o) * 3 + c)] : round8(v);
                }
        for (int64_t o = 0; o < oh; ++o)
            for (int64_t i = 0; i < ow * 3; ++i) {
                double v = 0;
                for (int64_t r = 0; r < h; ++r) v += wh[size_t(o)][size_t(r)] * t[size_t(r * ow * 3 + i)];
                const double want = oh == h ? t[size_t(o * ow * 3 + i)] : round8(v);
                const double got = y[size_t(o * ow * 3 + i)];
                INFO(h << "x" << w << " -> " << oh << "x" << ow << " value " << i);
                REQUIRE(std::fabs(got - want) <= 1.0);
                differ += got != want;
                ++values;
            }
    }
    INFO(differ << " of " << values << " values one level off");
    REQUIRE(differ * 1000 <= values);
}

TEST_CASE("resize_nearest picks floor(dst * in / out)", "[resample]") {
    uint32_t seed = 90;
    for (const Size& s : kSizes)
        for (auto [oh, ow] : {std::pair<int64_t, int64_t>{3, 5}, {2 * s.h, 2 * s.w}, {s.h, 17}}) {
            const auto x = randn(size_t(s.h * s.w * s.c), seed++);
            std::vector<float> y(size_t(oh * ow * s.c), NAN);
            resize_nearest(x.data(), s.h, s.w, s.c, oh, ow, y.data());
            for (int64_t oy = 0; oy < oh; ++oy)
                for (int64_t ox = 0; ox < ow; ++ox) {
                    // torch computes the ratio in float; an exact-integer product can land
                    // one below, so use the float ratio (the behaviour torch defines).
                    const int64_t iy = std::min<int64_t>(
                        s.h - 1, int64_t(std::floor(double(oy) * double(float(s.h) / float(oh)))));
                    const int64_t ix = std::min<int64_t>(
                        s.w - 1, int64_t(std::floor(double(ox) * double(float(s.w) / float(ow)))));
                    for (int64_t ch = 0; ch < s.c; ++ch)
                        REQUIRE(y[size_t((oy * ow + ox) * s.c + ch)] ==
                                x[size_t((iy * s.w + ix) * s.c + ch)]);
                }
        }
}

TEST_CASE("resampling matches torch 1.13 on stored cases", "[resample]") {
    std::ifstream f(std::string(NEMO_TESTS_DIR) + "/unit/data/resample_cases.json");
    REQUIRE(f.good());
    const auto j = nlohmann::json::parse(f);
    int n = 0;
    for (const auto& c : j.at("cases")) {
        const std::string kind = c.at("kind");
        const int64_t h = c.at("h"), w = c.at("w"), ch = c.at("c"), oh = c.at("out_h"),
                      ow = c.at("out_w");
        const auto x = c.at("x").get<std::vector<float>>();
        const auto ref = c.at("y").get<std::vector<float>>();
        const Isa active = active_isa();
        for (Isa isa : available_isas()) {
            set_isa(isa);
            std::vector<float> y(size_t(oh * ow * ch), NAN);
            if (kind == "bilinear2x") {
                REQUIRE((oh == 2 * h && ow == 2 * w));
                upsample_bilinear2x_align_corners(x.data(), h, w, ch, y.data());
            } else if (kind == "bicubic_scale") {
                resize_bicubic_scale(x.data(), h, w, ch, c.at("scale_h"), c.at("scale_w"), oh,
                                     ow, y.data());
            } else if (kind == "bicubic_antialias") {
                resize_bicubic_antialias(x.data(), h, w, ch, oh, ow, y.data());
            } else {
                REQUIRE(kind == "nearest");
                resize_nearest(x.data(), h, w, ch, oh, ow, y.data());
            }
            // Same formulas and summation order as torch; what remains is float rounding of
            // the source coordinates, which the cubic amplifies (torch's own float32 bicubic
            // result is 4e-6 away from its float64 one on these inputs).
            const double tol = kind == "nearest" ? 0.0 : kind == "bicubic_scale" ? 1e-5 : 2e-6;
            require_close(y, ref, tol,
                          kind + " " + std::to_string(h) + "x" + std::to_string(w) + " -> " +
                              std::to_string(oh) + "x" + std::to_string(ow) + " on " +
                              isa_name(isa));
        }
        set_isa(active);
        ++n;
    }
    REQUIRE(n == 17);
}
