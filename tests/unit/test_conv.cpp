// Convolutions (NHWC) against naive double-precision loops over torch-layout weights.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "core/bf16.hpp"
#include "core/error.hpp"
#include "kernels/conv.hpp"
#include "kernels/dispatch.hpp"
#include "kernels/winograd.hpp"
#include "tests/unit/test_util.hpp"

using namespace nemo::kernels;

using test_util::randn;

namespace {

// Reference value and the sum of |terms| (the scale float accumulation error grows with).
struct Ref {
    std::vector<double> y, mag;
};

Ref conv_ref(const std::vector<float>& x, int64_t n, int64_t h, int64_t w, int64_t cin,
             const std::vector<float>& wt, const float* bias, int64_t cout, int k, int stride,
             int pad, Epilogue ep, const float* residual) {
    const int64_t ho = (h + 2 * pad - k) / stride + 1, wo = (w + 2 * pad - k) / stride + 1;
    Ref r{std::vector<double>(size_t(n * ho * wo * cout)),
          std::vector<double>(size_t(n * ho * wo * cout))};
    for (int64_t b = 0; b < n; ++b)
        for (int64_t oy = 0; oy < ho; ++oy)
            for (int64_t ox = 0; ox < wo; ++ox)
                for (int64_t o = 0; o < cout; ++o) {
                    double s = bias ? bias[o] : 0.0, m = bias ? std::fabs(bias[o]) : 0.0;
                    for (int ky = 0; ky < k; ++ky)
                        for (int kx = 0; kx < k; ++kx) {
                            const int64_t iy = oy * stride - pad + ky, ix = ox * stride - pad + kx;
                            if (iy < 0 || iy >= h || ix < 0 || ix >= w) continue;
                            for (int64_t i = 0; i < cin; ++i) {
                                const double t = double(x[size_t(((b * h + iy) * w + ix) * cin + i)]) *
                                                 wt[size_t(((o * cin + i) * k + ky) * k + kx)];
                                s += t;
                                m += std::fabs(t);
                            }
                        }
                    const size_t at = size_t(((b * ho + oy) * wo + ox) * cout + o);
                    s = test_util::act_ref(ep, s);
                    if (residual) s += residual[at], m += std::fabs(residual[at]);
                    r.y[at] = s;
                    r.mag[at] = m;
                }
    return r;
}

// Errors relative to sum |terms|, worst measured over these cases: float accumulation over
// up to a few thousand terms 1.9e-7; Winograd F(4x4, 3x3) adds its transforms' rounding
// (entries up to 8): 4.4e-6; with bf16, the rounding of its transformed weights (and
// inputs), amplified by the transforms: 5.0e-2.
constexpr double kDirectBound = 1e-5;
constexpr double kWinogradBound = 2e-5;
constexpr double kWinogradBf16Bound = 1e-1;

void require_close(const std::vector<float>& y, const Ref& r, const char* what,
                   double rel = kDirectBound) {
    REQUIRE(y.size() == r.y.size());
    double worst = 0;
    size_t bad = 0;
    for (size_t i = 0; i < y.size(); ++i) {
        const double err = std::fabs(double(y[i]) - r.y[i]), bound = rel * r.mag[i] + 1e-6;
        worst = std::max(worst, err / bound);
        bad += err > bound;
    }
    INFO(what << ": " << bad << " of " << y.size() << " outside the bound, worst err/bound "
              << worst);
    REQUIRE(bad == 0);
}

struct ConvCase {
    int64_t n, h, w, cin, cout;
    int k, stride, pad;
    bool bias;
    Epilogue ep;
    bool residual;
    bool relu_input = false;
};

std::vector<float> rounded_bf16(std::vector<float> v) {
    for (float& x : v) x = nemo::bf16_to_f32(nemo::f32_to_bf16(x));
    return v;
}

// Precision::bf16 is checked against the double convolution of the operands the kernel
// multiplies: bf16 weights, and bf16 inputs where the ISA has bf16 dot products.
void run_conv(const ConvCase& c, uint32_t seed, Precision prec = Precision::f32) {
    const auto x = randn(size_t(c.n * c.h * c.w * c.cin), seed);
    const auto wt = randn(size_t(c.cout * c.cin * c.k * c.k), seed + 1);
    const auto b = randn(size_t(c.cout), seed + 2);
    const int64_t ho = conv_out_size(c.h, c.k, c.stride, c.pad);
    const int64_t wo = conv_out_size(c.w, c.k, c.stride, c.pad);
    const auto res = randn(size_t(c.n * ho * wo * c.cout), seed + 3);
    const PackedConv pc = PackedConv::pack(wt.data(), c.bias ? b.data() : nullptr, c.cout, c.cin,
                                           c.k, c.k, {c.stride, c.pad, c.ep}, prec);
    // PackedConv's own choice: Winograd for 3x3 / stride 1 / pad 1 without GELU or LeakyReLU.
    const bool winograd = c.k == 3 && c.stride == 1 && c.pad == 1 &&
                          (c.ep == Epilogue::none || c.ep == Epilogue::relu);
    REQUIRE(pc.winograd() == winograd);
    std::vector<float> xin = x;
    if (c.relu_input)
        for (float& v : xin) v = std::max(v, 0.0f);
    const bool bf16 = prec == Precision::bf16;
    const Isa active = active_isa();
    for (Isa isa : available_isas()) {
        set_isa(isa);
        // Winograd's products run on transformed inputs: bf16 rounds those, not x.
        // Winograd rounds its transformed weights (and inputs) to bf16: checked against the
        // exact operands with a bf16 bound.
        const bool round_x = bf16 && bf16_dot_available() && !winograd;
        const Ref r = conv_ref(round_x ? rounded_bf16(xin) : xin, c.n, c.h, c.w,
                               c.cin, bf16 && !winograd ? rounded_bf16(wt) : wt,
                               c.bias ? b.data() : nullptr,
                               c.cout, c.k, c.stride, c.pad, c.ep, c.residual ? res.data() : nullptr);
        std::vector<float> y(size_t(c.n * ho * wo * c.cout), NAN);
        conv2d(x.data(), c.n, c.h, c.w, pc, y.data(), c.residual ? res.data() : nullptr,
               c.relu_input);
        INFO(isa_name(isa) << " " << precision_name(prec) << " conv " << c.k << "x" << c.k << " s"
                           << c.stride << " p" << c.pad << " [" << c.n << ", " << c.h << ", " << c.w
                           << ", " << c.cin << "] -> " << c.cout << (winograd ? " winograd" : "")
                           << (c.relu_input ? " relu input" : ""));
        require_close(y, r, "conv2d",
                      !winograd ? kDirectBound : bf16 ? kWinogradBf16Bound : kWinogradBound);
    }
    set_isa(active);
}

}  // namespace

TEST_CASE("conv2d 3x3 stride 1 pad 1, odd sizes, bias on/off, epilogues, residual", "[conv]") {
    uint32_t seed = 10;
    for (bool bias : {false, true})
        for (Epilogue ep : {Epilogue::none, Epilogue::relu, Epilogue::gelu, Epilogue::leaky_relu})
            for (bool residual : {false, true})
                run_conv({2, 7, 9, 5, 11, 3, 1, 1, bias, ep, residual}, seed++);
    run_conv({1, 1, 1, 3, 4, 3, 1, 1, true, Epilogue::none, false}, seed++);  // all padding
    run_conv({1, 5, 3, 33, 17, 3, 1, 1, true, Epilogue::relu, true}, seed++);
}

TEST_CASE("conv2d with Precision::bf16: 3x3 s1/s2 (odd and even k), 1x1, residual", "[conv][bf16]") {
    uint32_t seed = 70;
    run_conv({2, 7, 9, 5, 11, 3, 1, 1, true, Epilogue::relu, true}, seed++, Precision::bf16);  // k 45
    run_conv({1, 5, 3, 34, 17, 3, 1, 1, false, Epilogue::none, false}, seed++, Precision::bf16);
    run_conv({2, 7, 8, 7, 13, 3, 2, 1, true, Epilogue::gelu, true}, seed++, Precision::bf16);
    run_conv({1, 1, 1, 3, 4, 3, 1, 1, true, Epilogue::none, false}, seed++, Precision::bf16);
    run_conv({1, 6, 5, 33, 40, 1, 1, 0, true, Epilogue::none, true}, seed++, Precision::bf16);
}

TEST_CASE("conv2d 3x3 stride 2 pad 1 with odd sizes", "[conv]") {
    uint32_t seed = 40;
    for (int64_t h : {7, 8})
        for (int64_t w : {9, 6}) run_conv({2, h, w, 7, 13, 3, 2, 1, true, Epilogue::none, false}, seed++);
    run_conv({1, 3, 5, 9, 5, 3, 2, 1, false, Epilogue::gelu, true}, seed++);
}

TEST_CASE("conv2d 1x1 (one linear) and 1x1 stride 2 (patch path)", "[conv]") {
    run_conv({2, 5, 7, 13, 9, 1, 1, 0, true, Epilogue::none, false}, 60);
    run_conv({1, 3, 3, 1, 1, 1, 1, 0, false, Epilogue::relu, true}, 61);
    run_conv({1, 5, 7, 13, 9, 1, 2, 0, true, Epilogue::none, true}, 62);
}

TEST_CASE("conv2d patch embedding (k == stride, no pad, ragged border dropped)", "[conv]") {
    run_conv({1, 15, 10, 3, 7, 5, 5, 0, true, Epilogue::none, false}, 70);
    run_conv({2, 28, 14, 3, 19, 14, 14, 0, true, Epilogue::none, false}, 71);
}

TEST_CASE("conv2d splits the im2col work into bounded chunks", "[conv]") {
    // 2700 patch values per pixel: several chunks per thread, not aligned to rows or images.
    // (LeakyReLU and GELU: PackedConv keeps these 3x3 / stride 1 convs on im2col.)
    run_conv({1, 45, 40, 300, 7, 3, 1, 1, true, Epilogue::leaky_relu, true}, 80);
    run_conv({3, 20, 15, 300, 5, 3, 1, 1, false, Epilogue::gelu, true}, 81);
    run_conv({3, 7, 9, 5, 6, 3, 2, 1, true, Epilogue::gelu, false}, 82);
}

TEST_CASE("conv2d with a ReLU on its input, on each algorithm", "[conv]") {
    run_conv({2, 7, 9, 5, 11, 3, 1, 1, true, Epilogue::relu, true, true}, 90);        // Winograd
    run_conv({1, 6, 5, 7, 4, 3, 1, 1, false, Epilogue::none, false, true}, 91);       // Winograd
    run_conv({2, 7, 9, 5, 11, 3, 1, 1, true, Epilogue::leaky_relu, true, true}, 92);  // im2col
    run_conv({1, 5, 7, 13, 9, 1, 1, 0, true, Epilogue::none, true, true}, 93);        // 1x1
    run_conv({1, 7, 7, 6, 5, 3, 2, 1, true, Epilogue::none, false, true}, 94);        // stride 2
}

TEST_CASE("conv2d rejects an input smaller than the kernel", "[conv]") {
    const auto wt = randn(2 * 3 * 5 * 5, 1);
    const PackedConv pc = PackedConv::pack(wt.data(), nullptr, 2, 3, 5, 5, {5, 0});
    std::vector<float> x(3 * 3 * 3), y(16);
    REQUIRE_THROWS_AS(conv2d(x.data(), 1, 3, 3, pc, y.data()), nemo::Error);
    REQUIRE_THROWS_AS(PackedConv::pack(wt.data(), nullptr, 2, 3, 5, 5, {0, 0}), nemo::Error);
}

namespace {

void run_conv_transpose(int64_t n, int64_t h, int64_t w, int64_t cin, int64_t cout, int k,
                        bool with_bias, uint32_t seed) {
    const auto x = randn(size_t(n * h * w * cin), seed);
    const auto wt = randn(size_t(cin * cout * k * k), seed + 1);
    const auto b = randn(size_t(cout), seed + 2);
    const PackedConvTranspose pc =
        PackedConvTranspose::pack(wt.data(), with_bias ? b.data() : nullptr, cin, cout, k);
    const int64_t H = h * k, W = w * k;
    const size_t size = size_t(n * H * W * cout);
    Ref r{std::vector<double>(size), std::vector<double>(size)};
    for (int64_t bi = 0; bi < n; ++bi)
        for (int64_t oy = 0; oy < H; ++oy)
            for (int64_t ox = 0; ox < W; ++ox)
                for (int64_t o = 0; o < cout; ++o) {
                    const int64_t iy = oy / k, ix = ox / k, ky = oy % k, kx = ox % k;
                    double s = with_bias ? b[size_t(o)] : 0.0, m = std::fabs(s);
                    for (int64_t i = 0; i < cin; ++i) {
                        const double t = double(x[size_t(((bi * h + iy) * w + ix) * cin + i)]) *
                                         wt[size_t(((i * cout + o) * k + ky) * k + kx)];
                        s += t;
                        m += std::fabs(t);
                    }
                    const size_t at = size_t(((bi * H + oy) * W + ox) * cout + o);
                    r.y[at] = s;
                    r.mag[at] = m;
                }
    const Isa active = active_isa();
    for (Isa isa : available_isas()) {
        set_isa(isa);
        std::vector<float> y(size, NAN);
        conv_transpose(x.data(), n, h, w, pc, y.data());
        INFO(isa_name(isa) << " conv_transpose k" << k << " [" << n << ", " << h << ", " << w
                           << ", " << cin << "] -> " << cout << (with_bias ? " bias" : ""));
        require_close(y, r, "conv_transpose");
    }
    set_isa(active);
}

}  // namespace

TEST_CASE("conv_transpose k == stride 2 and 4, odd sizes, bias on/off", "[conv]") {
    uint32_t seed = 100;
    for (int k : {2, 4})
        for (bool bias : {false, true}) run_conv_transpose(2, 3, 5, 7, 9, k, bias, seed++);
    run_conv_transpose(1, 1, 1, 1, 1, 2, true, seed++);
}

TEST_CASE("conv_transpose tiles its product buffer over input rows", "[conv]") {
    // 50 pixels x 16 x 200 outputs = 160k floats per input row: several tiles.
    run_conv_transpose(1, 30, 50, 5, 200, 4, true, 120);
}

TEST_CASE("fold_batchnorm: conv of folded weights == batchnorm(conv)", "[conv]") {
    const int64_t n = 1, h = 5, w = 6, cin = 4, cout = 7;
    const int k = 3;
    const auto x = randn(size_t(n * h * w * cin), 200);
    auto wt = randn(size_t(cout * cin * k * k), 201);
    auto b = randn(size_t(cout), 202);
    const auto gamma = randn(size_t(cout), 203), beta = randn(size_t(cout), 204),
               mean = randn(size_t(cout), 205);
    std::vector<float> var = randn(size_t(cout), 206);
    for (auto& v : var) v = 0.1f + v * v;
    const float eps = 1e-5f;
    const Ref plain = conv_ref(x, n, h, w, cin, wt, b.data(), cout, k, 1, 1, Epilogue::none, nullptr);
    fold_batchnorm(wt.data(), b.data(), cout, cin * k * k, gamma.data(), beta.data(), mean.data(),
                   var.data(), eps);
    const PackedConv pc = PackedConv::pack(wt.data(), b.data(), cout, cin, k, k, {1, 1});
    std::vector<float> y(plain.y.size());
    conv2d(x.data(), n, h, w, pc, y.data());
    Ref bn = plain;
    for (size_t i = 0; i < y.size(); ++i) {
        const size_t o = i % size_t(cout);
        const double s = gamma[o] / std::sqrt(double(var[o]) + eps);
        bn.y[i] = (plain.y[i] - mean[o]) * s + beta[o];
        bn.mag[i] = (plain.mag[i] + std::fabs(mean[o])) * std::fabs(s) + std::fabs(beta[o]);
    }
    require_close(y, bn, "fold_batchnorm", kWinogradBound);
}

TEST_CASE("Winograd3x3 with tile 2 and 4 equals conv3x3 p1 [relu input, relu, residual]",
          "[conv]") {
    struct Case {
        int64_t n, h, w, cin, cout;
        bool bias, relu_in, relu, res;
    };
    const Case cases[] = {
        {1, 3, 5, 7, 5, true, false, false, false}, {2, 4, 4, 5, 9, true, true, true, true},
        {1, 1, 1, 3, 2, false, false, false, true}, {3, 7, 9, 17, 6, true, true, false, true},
    };
    uint32_t seed = 300;
    const Isa active = active_isa();
    for (const int tile : {2, 4})
        for (const Case& c : cases) {
            const auto x = randn(size_t(c.n * c.h * c.w * c.cin), seed++);
            const auto wt = randn(size_t(c.cout * c.cin * 9), seed++);
            const auto bias = randn(size_t(c.cout), seed++);
            const auto res = randn(size_t(c.n * c.h * c.w * c.cout), seed++);
            std::vector<float> xin = x;
            if (c.relu_in)
                for (float& v : xin) v = std::max(v, 0.0f);
            const Ref r = conv_ref(xin, c.n, c.h, c.w, c.cin, wt, c.bias ? bias.data() : nullptr,
                                   c.cout, 3, 1, 1, c.relu ? Epilogue::relu : Epilogue::none,
                                   c.res ? res.data() : nullptr);
            const auto wg = Winograd3x3::pack(wt.data(), c.bias ? bias.data() : nullptr, c.cout,
                                              c.cin, tile);
            REQUIRE(wg.tile() == tile);
            for (Isa isa : available_isas()) {
                set_isa(isa);
                std::vector<float> y(r.y.size(), NAN);
                wg.forward(x.data(), c.n, c.h, c.w, y.data(),
                           c.relu ? Epilogue::relu : Epilogue::none, c.relu_in,
                           c.res ? res.data() : nullptr);
                INFO(isa_name(isa) << " tile " << tile << " [" << c.n << ", " << c.h << ", " << c.w
                                   << ", " << c.cin << "] -> " << c.cout);
                require_close(y, r, "Winograd3x3", kWinogradBound);
            }
        }
    set_isa(active);
    float x = 0, y = 0;
    REQUIRE_THROWS_AS(Winograd3x3().forward(&x, 1, 1, 1, &y), nemo::Error);
    REQUIRE_THROWS_AS(Winograd3x3::pack(&x, nullptr, 1, 1, 3), nemo::Error);
}

TEST_CASE("phase_scatter_add equals its sum in double, odd sizes, strides 1 to 4", "[conv]") {
    struct Case {
        int64_t h, w, c;
        int s;
        bool bias;
    };
    uint32_t seed = 400;
    std::mt19937 rng(401);
    const Isa active = active_isa();
    for (const Case& c : {Case{3, 5, 7, 3, true}, Case{1, 1, 3, 4, false}, Case{5, 2, 9, 2, true},
                          Case{4, 3, 5, 1, false}}) {
        // Terms over every neighbour offset and phase, some repeated (sums in term order).
        std::vector<PhaseTerm> terms;
        std::uniform_int_distribution<int> off(-1, 1), phase(0, c.s - 1);
        for (int k = 0; k < 2 * c.s * c.s + 3; ++k)
            terms.push_back({off(rng), off(rng), phase(rng), phase(rng)});
        const int64_t nt = int64_t(terms.size()), ho = c.h * c.s, wo = c.w * c.s;
        const auto t = randn(size_t(c.h * c.w * nt * c.c), seed++);
        const auto bias = randn(size_t(c.c), seed++);
        const size_t size = size_t(ho * wo * c.c);
        Ref r{std::vector<double>(size), std::vector<double>(size)};
        for (int64_t oy = 0; oy < ho; ++oy)
            for (int64_t ox = 0; ox < wo; ++ox)
                for (int64_t ch = 0; ch < c.c; ++ch) {
                    double v = c.bias ? bias[size_t(ch)] : 0.0, m = std::fabs(v);
                    for (int64_t k = 0; k < nt; ++k) {
                        const PhaseTerm& q = terms[size_t(k)];
                        const int64_t si = oy / c.s + q.di, sj = ox / c.s + q.dj;
                        if (q.py != oy % c.s || q.px != ox % c.s || si < 0 || si >= c.h ||
                            sj < 0 || sj >= c.w)
                            continue;
                        const double tv = t[size_t((si * c.w + sj) * nt * c.c + k * c.c + ch)];
                        v += tv;
                        m += std::fabs(tv);
                    }
                    r.y[size_t((oy * wo + ox) * c.c + ch)] = v;
                    r.mag[size_t((oy * wo + ox) * c.c + ch)] = m;
                }
        for (Isa isa : available_isas()) {
            set_isa(isa);
            std::vector<float> y(r.y.size(), NAN);
            phase_scatter_add(t.data(), c.h, c.w, c.c, c.s, terms, c.bias ? bias.data() : nullptr,
                              y.data());
            INFO(isa_name(isa) << " [" << c.h << ", " << c.w << ", " << c.c << "] s " << c.s);
            require_close(y, r, "phase_scatter_add");
        }
    }
    set_isa(active);
    float x = 0;
    REQUIRE_THROWS_AS(phase_scatter_add(&x, 0, 1, 1, 2, {}, nullptr, &x), nemo::Error);
}
