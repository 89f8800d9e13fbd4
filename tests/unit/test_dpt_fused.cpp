// The model layer's fused DPT operators (nets/dpt_fused.hpp) vs the unfused composition
// computed naively in double.
#include <catch2/catch.hpp>

#include <cmath>
#include <random>
#include <vector>

#include "core/error.hpp"
#include "nets/dpt_fused.hpp"

namespace k = nemo::kernels;
namespace nets = nemo::nets;
using Vec = std::vector<double>;

namespace {

std::vector<float> random_floats(size_t n, std::mt19937& rng, float scale = 1.0f) {
    std::normal_distribution<float> d(0.0f, scale);
    std::vector<float> v(n);
    for (float& x : v) x = d(rng);
    return v;
}

// ConvTranspose2d k = s, no padding: x [h, w, cin], w [cin, cout, s, s] -> [hs, ws, cout].
Vec conv_transpose_ref(const std::vector<float>& x, int64_t h, int64_t w, int64_t cin,
                       const std::vector<float>& wt, const float* bias, int64_t cout, int s) {
    Vec y(size_t(h * s * w * s * cout), 0.0);
    for (int64_t i = 0; i < h; ++i)
        for (int64_t j = 0; j < w; ++j)
            for (int py = 0; py < s; ++py)
                for (int px = 0; px < s; ++px)
                    for (int64_t o = 0; o < cout; ++o) {
                        double acc = bias ? bias[o] : 0.0;
                        for (int64_t c = 0; c < cin; ++c)
                            acc += double(x[size_t((i * w + j) * cin + c)]) *
                                   wt[size_t(((c * cout + o) * s + py) * s + px)];
                        y[size_t(((i * s + py) * w * s + j * s + px) * cout + o)] = acc;
                    }
    return y;
}

// Conv2d stride 1, zero padding k/2: x [h, w, cin], w [cout, cin, kk, kk].
Vec conv_ref(const Vec& x, int64_t h, int64_t w, int64_t cin, const std::vector<float>& wc,
             const float* bias, int64_t cout, int kk) {
    const int pad = kk / 2;
    Vec y(size_t(h * w * cout), 0.0);
    for (int64_t i = 0; i < h; ++i)
        for (int64_t j = 0; j < w; ++j)
            for (int64_t o = 0; o < cout; ++o) {
                double acc = bias ? bias[o] : 0.0;
                for (int ky = 0; ky < kk; ++ky)
                    for (int kx = 0; kx < kk; ++kx) {
                        const int64_t si = i + ky - pad, sj = j + kx - pad;
                        if (si < 0 || si >= h || sj < 0 || sj >= w) continue;
                        for (int64_t c = 0; c < cin; ++c)
                            acc += x[size_t((si * w + sj) * cin + c)] *
                                   wc[size_t(((o * cin + c) * kk + ky) * kk + kx)];
                    }
                y[size_t((i * w + j) * cout + o)] = acc;
            }
    return y;
}

// torch bilinear x2, align_corners=True: src = dst * (in - 1) / (out - 1).
Vec upsample_ref(const Vec& x, int64_t h, int64_t w, int64_t c) {
    const int64_t ho = 2 * h, wo = 2 * w;
    Vec y(size_t(ho * wo * c));
    auto coord = [](int64_t d, int64_t in, int64_t out, int64_t& i0, int64_t& i1, double& f) {
        const double src = out > 1 ? double(d) * double(in - 1) / double(out - 1) : 0.0;
        i0 = std::min<int64_t>(int64_t(std::floor(src)), in - 1);
        i1 = std::min<int64_t>(i0 + 1, in - 1);
        f = src - double(i0);
    };
    for (int64_t oy = 0; oy < ho; ++oy)
        for (int64_t ox = 0; ox < wo; ++ox) {
            int64_t y0, y1, x0, x1;
            double fy, fx;
            coord(oy, h, ho, y0, y1, fy);
            coord(ox, w, wo, x0, x1, fx);
            for (int64_t ch = 0; ch < c; ++ch) {
                auto at = [&](int64_t a, int64_t b) { return x[size_t((a * w + b) * c + ch)]; };
                y[size_t((oy * wo + ox) * c + ch)] =
                    (1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x1)) +
                    fy * ((1 - fx) * at(y1, x0) + fx * at(y1, x1));
            }
        }
    return y;
}

double rel_l2(const float* got, const Vec& want) {
    double num = 0, den = 0;
    for (size_t i = 0; i < want.size(); ++i) {
        num += (got[i] - want[i]) * (got[i] - want[i]);
        den += want[i] * want[i];
    }
    return std::sqrt(num / std::max(den, 1e-300));
}

}  // namespace

TEST_CASE("FusedUpConv3x3 equals ConvTranspose(k=s) then conv3x3 p1", "[nets][dpt]") {
    std::mt19937 rng(7);
    struct Case {
        int64_t n, h, w, cin, cmid, cout;
        int s;
        bool bt, b3;
    };
    const Case cases[] = {
        {1, 3, 5, 5, 7, 6, 4, true, false},  {2, 5, 3, 9, 4, 11, 2, true, true},
        {1, 1, 1, 3, 3, 3, 4, true, true},   {1, 2, 7, 6, 5, 3, 3, false, true},
        {1, 4, 1, 4, 6, 5, 1, true, false},  {1, 1, 6, 17, 13, 19, 2, true, false},
    };
    for (const Case& c : cases) {
        INFO("n " << c.n << " h " << c.h << " w " << c.w << " cin " << c.cin << " cmid "
                  << c.cmid << " cout " << c.cout << " s " << c.s);
        const auto x = random_floats(size_t(c.n * c.h * c.w * c.cin), rng);
        const auto wt = random_floats(size_t(c.cin * c.cmid * c.s * c.s), rng);
        const auto bt = random_floats(size_t(c.cmid), rng, 2.0f);  // large: borders matter
        const auto w3 = random_floats(size_t(c.cout * c.cmid * 9), rng);
        const auto b3 = random_floats(size_t(c.cout), rng);
        const float* btp = c.bt ? bt.data() : nullptr;
        const float* b3p = c.b3 ? b3.data() : nullptr;
        const auto f = nets::FusedUpConv3x3::pack(wt.data(), btp, c.cin, c.cmid, c.s, w3.data(),
                                               b3p, c.cout);
        REQUIRE(f.cin() == c.cin);
        REQUIRE(f.cout() == c.cout);
        const int64_t ho = c.h * c.s, wo = c.w * c.s;
        std::vector<float> y(size_t(c.n * ho * wo * c.cout), -1e30f);
        f.forward(x.data(), c.n, c.h, c.w, y.data());
        for (int64_t b = 0; b < c.n; ++b) {
            const std::vector<float> xb(x.begin() + b * c.h * c.w * c.cin,
                                        x.begin() + (b + 1) * c.h * c.w * c.cin);
            const Vec u = conv_transpose_ref(xb, c.h, c.w, c.cin, wt, btp, c.cmid, c.s);
            const Vec want = conv_ref(u, ho, wo, c.cmid, w3, b3p, c.cout, 3);
            const float* got = y.data() + b * ho * wo * c.cout;
            CHECK(rel_l2(got, want) < 1e-6);
            double max_err = 0;
            for (size_t i = 0; i < want.size(); ++i)
                max_err = std::max(max_err, std::abs(got[i] - want[i]));
            CHECK(max_err < 1e-4);
        }
        // (s+2)^2 blocks per input pixel, minus the ones that fall off the border.
        CHECK(f.flops(1, 16, 16) > 2.0 * 16 * 16 * c.cin * c.cout);
    }
}

TEST_CASE("FusedUpConv3x3 rejects unpacked use and empty input", "[nets][dpt]") {
    nets::FusedUpConv3x3 f;
    float x = 0, y = 0;
    REQUIRE_THROWS_AS(f.forward(&x, 1, 1, 1, &y), nemo::Error);
    REQUIRE_THROWS_AS(nets::FusedUpConv3x3::pack(&x, nullptr, 0, 1, 2, &x, nullptr, 1),
                      nemo::Error);
}

TEST_CASE("UpsampleConv3x3 equals [conv1x1,] bilinear x2, conv3x3 p1 [, relu]",
          "[nets][dpt]") {
    std::mt19937 rng(17);
    struct Case {
        int64_t n, h, w, cin, cmid, cout;
        bool pre, b1, b3, relu;
    };
    const Case cases[] = {
        {1, 3, 5, 6, 7, 5, true, true, true, false},   {2, 4, 3, 5, 5, 9, false, false, true, true},
        {1, 1, 1, 3, 4, 2, true, true, false, false},  {1, 1, 6, 4, 4, 3, false, false, false, false},
        {1, 5, 2, 11, 3, 13, true, false, true, true}, {1, 7, 7, 3, 9, 4, true, true, true, true},
    };
    for (const Case& c : cases) {
        INFO("n " << c.n << " h " << c.h << " w " << c.w << " cin " << c.cin << " cmid " << c.cmid
                  << " cout " << c.cout << " pre " << c.pre << " relu " << c.relu);
        const int64_t cmid = c.pre ? c.cmid : c.cin;
        const auto x = random_floats(size_t(c.n * c.h * c.w * c.cin), rng);
        const auto w1 = random_floats(size_t(cmid * c.cin), rng);
        const auto b1 = random_floats(size_t(cmid), rng, 2.0f);  // large: borders matter
        const auto w3 = random_floats(size_t(c.cout * cmid * 9), rng);
        const auto b3 = random_floats(size_t(c.cout), rng);
        const float* w1p = c.pre ? w1.data() : nullptr;
        const float* b1p = c.pre && c.b1 ? b1.data() : nullptr;
        const float* b3p = c.b3 ? b3.data() : nullptr;
        const auto u = nets::UpsampleConv3x3::pack(w3.data(), b3p, c.cout, cmid, w1p, b1p, c.cin);
        REQUIRE(u.cin() == c.cin);
        REQUIRE(u.cout() == c.cout);
        const int64_t ho = 2 * c.h, wo = 2 * c.w;
        std::vector<float> y(size_t(c.n * ho * wo * c.cout), -1e30f);
        u.forward(x.data(), c.n, c.h, c.w, y.data(),
                  c.relu ? k::Epilogue::relu : k::Epilogue::none);
        for (int64_t b = 0; b < c.n; ++b) {
            Vec xb(x.begin() + b * c.h * c.w * c.cin, x.begin() + (b + 1) * c.h * c.w * c.cin);
            if (c.pre) xb = conv_ref(xb, c.h, c.w, c.cin, w1, b1p, cmid, 1);
            Vec want = conv_ref(upsample_ref(xb, c.h, c.w, cmid), ho, wo, cmid, w3, b3p, c.cout, 3);
            if (c.relu)
                for (double& v : want) v = std::max(v, 0.0);
            CHECK(rel_l2(y.data() + b * ho * wo * c.cout, want) < 1e-6);
        }
    }
    const std::vector<float> w(9 * 4 * 3, 0.5f);
    REQUIRE_THROWS_AS(nets::UpsampleConv3x3::pack(w.data(), nullptr, 4, 3, nullptr, nullptr, 2),
                      nemo::Error);
    float x = 0, y = 0;
    REQUIRE_THROWS_AS(nets::UpsampleConv3x3().forward(&x, 1, 1, 1, &y), nemo::Error);
}

TEST_CASE("conv1x1_upsample2x equals upsample then conv1x1", "[nets][dpt]") {
    std::mt19937 rng(11);
    struct Case {
        int64_t n, h, w, cin, cout;
    };
    for (const Case& c : {Case{1, 3, 5, 7, 5}, Case{2, 1, 4, 3, 9}, Case{1, 6, 1, 13, 2},
                          Case{1, 1, 1, 4, 4}}) {
        INFO("n " << c.n << " h " << c.h << " w " << c.w << " cin " << c.cin << " cout "
                  << c.cout);
        const auto x = random_floats(size_t(c.n * c.h * c.w * c.cin), rng);
        const auto wc = random_floats(size_t(c.cout * c.cin), rng);
        const auto bias = random_floats(size_t(c.cout), rng, 3.0f);
        const auto conv = k::PackedConv::pack(wc.data(), bias.data(), c.cout, c.cin, 1, 1);
        std::vector<float> tmp(size_t(c.n * c.h * c.w * c.cout));
        std::vector<float> y(size_t(c.n * 4 * c.h * c.w * c.cout));
        nets::conv1x1_upsample2x(x.data(), c.n, c.h, c.w, conv, tmp.data(), y.data());
        for (int64_t b = 0; b < c.n; ++b) {
            const Vec xb(x.begin() + b * c.h * c.w * c.cin,
                         x.begin() + (b + 1) * c.h * c.w * c.cin);
            const Vec want = conv_ref(upsample_ref(xb, c.h, c.w, c.cin), 2 * c.h, 2 * c.w,
                                      c.cin, wc, bias.data(), c.cout, 1);
            CHECK(rel_l2(y.data() + b * 4 * c.h * c.w * c.cout, want) < 1e-6);
        }
    }
    const auto conv3 =
        k::PackedConv::pack(std::vector<float>(9, 1.0f).data(), nullptr, 1, 1, 3, 3, {1, 1});
    float x = 0, t = 0, y[4];
    REQUIRE_THROWS_AS(nets::conv1x1_upsample2x(&x, 1, 1, 1, conv3, &t, y), nemo::Error);
}
