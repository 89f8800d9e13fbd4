// Elementwise maps against double precision; VJPs against central finite differences.
#include <catch2/catch.hpp>

#include <cmath>
#include <functional>
#include <random>
#include <vector>

#include "kernels/activations.hpp"
#include "kernels/dispatch.hpp"
#include "tests/unit/test_util.hpp"

using namespace nemo::kernels;

using test_util::randn;

namespace {

// Sizes: a tail-only one, an odd one, and one above the parallel threshold.
const int64_t kSizes[] = {3, 1001, 40001};

double gelu_d(double x) { return 0.5 * x * (1.0 + std::erf(x / std::sqrt(2.0))); }

using Map = std::function<void(const float*, float*, int64_t)>;

// Checks y = f(x) out of place and in place against the double function.
void check_map(const char* name, const Map& f, double (*ref)(double), double tol,
               float sd = 3.0f) {
    for (int64_t n : kSizes) {
        auto x = randn(size_t(n), uint32_t(n), 0.0f, sd);
        x[0] = 0.0f;
        std::vector<float> y(size_t(n), NAN);
        f(x.data(), y.data(), n);
        for (int64_t i = 0; i < n; ++i) {
            const double r = ref(double(x[size_t(i)]));
            INFO(name << " n " << n << " x " << x[size_t(i)]);
            REQUIRE(y[size_t(i)] == Approx(r).epsilon(tol).margin(tol));
        }
        f(x.data(), x.data(), n);
        REQUIRE(x == y);
    }
}

}  // namespace

TEST_CASE("gelu, relu, leaky_relu, sigmoid, tanh, softplus match double precision", "[act]") {
    const Isa active = active_isa();
    for (Isa isa : available_isas()) {  // gelu's erf is the ISA's vectorised one
        set_isa(isa);
        INFO(isa_name(isa));
        check_map("gelu", gelu, gelu_d, 2e-6);
    }
    set_isa(active);
    check_map("relu", relu, [](double v) { return v > 0 ? v : 0.0; }, 0);
    check_map("leaky_relu", [](const float* x, float* y, int64_t n) { leaky_relu(x, y, n, 0.01f); },
              [](double v) { return v > 0 ? v : 0.01 * v; }, 1e-7);
    check_map("sigmoid", sigmoid, [](double v) { return 1.0 / (1.0 + std::exp(-v)); }, 2e-6);
    check_map("tanh", nemo::kernels::tanh, [](double v) { return std::tanh(v); }, 2e-6);
    // Softplus: wide inputs so the threshold (x > 20 returns x) is crossed both ways.
    check_map("softplus", softplus,
              [](double v) { return v > 20 ? v : std::log1p(std::exp(v)); }, 2e-6, 15.0f);
}

TEST_CASE("softplus threshold is torch's (beta 1, threshold 20)", "[act]") {
    const float x[3] = {20.0f, 20.5f, -30.0f};
    float y[3];
    softplus(x, y, 3);
    REQUIRE(y[0] == Approx(std::log1p(std::exp(20.0))));
    REQUIRE(y[1] == 20.5f);
    REQUIRE(y[2] == Approx(std::exp(-30.0)).epsilon(1e-5));
}

TEST_CASE("gelu_backward and tanh_backward match finite differences", "[act]") {
    const Isa active = active_isa();
    for (Isa isa : available_isas()) {
        set_isa(isa);
        INFO(isa_name(isa));
        for (int64_t n : kSizes) {
            const auto x = randn(size_t(n), uint32_t(7 + n), 0.0f, 3.0f);
            const auto dy = randn(size_t(n), uint32_t(9 + n));
            std::vector<float> dx(size_t(n), NAN), t(static_cast<size_t>(n)), dxt(size_t(n), NAN);
            gelu_backward(x.data(), dy.data(), dx.data(), n);
            nemo::kernels::tanh(x.data(), t.data(), n);
            tanh_backward(t.data(), dy.data(), dxt.data(), n);
            const double h = 1e-5;
            for (int64_t i = 0; i < n; ++i) {
                const double xi = x[size_t(i)], g = dy[size_t(i)];
                const double fd_gelu = g * (gelu_d(xi + h) - gelu_d(xi - h)) / (2 * h);
                const double fd_tanh = g * (std::tanh(xi + h) - std::tanh(xi - h)) / (2 * h);
                INFO("n " << n << " x " << xi);
                REQUIRE(dx[size_t(i)] == Approx(fd_gelu).margin(1e-5).epsilon(1e-5));
                REQUIRE(dxt[size_t(i)] == Approx(fd_tanh).margin(1e-5).epsilon(1e-4));
            }
            // in place: dx aliases dy
            auto d = dy;
            gelu_backward(x.data(), d.data(), d.data(), n);
            REQUIRE(d == dx);
        }
    }
    set_isa(active);
}

TEST_CASE("softmax_rows matches double precision, large logits, odd widths", "[act]") {
    for (int64_t cols : {1, 7, 1500}) {
        const int64_t rows = 37;
        auto x = randn(size_t(rows * cols), uint32_t(cols), 0.0f, 10.0f);
        x[0] = 80.0f;  // exp would overflow without the max shift
        const auto x0 = x;
        softmax_rows(x.data(), rows, cols);
        for (int64_t r = 0; r < rows; ++r) {
            double mx = -INFINITY, s = 0;
            for (int64_t j = 0; j < cols; ++j) mx = std::max(mx, double(x0[size_t(r * cols + j)]));
            for (int64_t j = 0; j < cols; ++j) s += std::exp(double(x0[size_t(r * cols + j)]) - mx);
            for (int64_t j = 0; j < cols; ++j) {
                const double p = std::exp(double(x0[size_t(r * cols + j)]) - mx) / s;
                REQUIRE(x[size_t(r * cols + j)] == Approx(p).epsilon(1e-5).margin(1e-7));
            }
        }
    }
}
