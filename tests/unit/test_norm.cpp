// LayerNorm forward against double precision, backward against central finite
// differences of the double-precision forward.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "kernels/dispatch.hpp"
#include "kernels/gemm.hpp"
#include "kernels/microkernels.hpp"
#include "kernels/norm.hpp"
#include "tests/unit/test_util.hpp"

using namespace nemo::kernels;

using test_util::randn;

namespace {

// One row in double: y, and the mean / rstd it used.
std::vector<double> ln_row(const double* x, int64_t n, const float* g, const float* b, double eps,
                           double* mean = nullptr, double* rstd = nullptr) {
    double mu = 0, var = 0;
    for (int64_t j = 0; j < n; ++j) mu += x[j];
    mu /= double(n);
    for (int64_t j = 0; j < n; ++j) var += (x[j] - mu) * (x[j] - mu);
    const double rs = 1.0 / std::sqrt(var / double(n) + eps);
    std::vector<double> y(static_cast<size_t>(n));
    for (int64_t j = 0; j < n; ++j) y[size_t(j)] = (x[j] - mu) * rs * g[j] + b[j];
    if (mean) *mean = mu;
    if (rstd) *rstd = rs;
    return y;
}

}  // namespace

TEST_CASE("layernorm matches double precision, strided rows, saves mean/rstd", "[norm]") {
    for (int64_t cols : {1, 7, 33, 771}) {
        for (float offset : {0.0f, 100.0f}) {  // a large mean tests the variance's stability
            const int64_t rows = 5, ldx = cols + 3, ldy = cols + 5;
            const float eps = cols == 771 ? 1e-6f : 1e-5f;
            const auto x = randn(size_t(rows * ldx), uint32_t(cols), offset, 2.0f);
            const auto g = randn(size_t(cols), 2), b = randn(size_t(cols), 3);
            std::vector<float> y(size_t(rows * ldy), NAN), mean(rows), rstd(rows);
            layernorm(x.data(), ldx, rows, cols, g.data(), b.data(), eps, y.data(), ldy,
                      mean.data(), rstd.data());
            for (int64_t r = 0; r < rows; ++r) {
                std::vector<double> xd(x.begin() + r * ldx, x.begin() + r * ldx + cols);
                double mu, rs;
                const auto yd = ln_row(xd.data(), cols, g.data(), b.data(), eps, &mu, &rs);
                INFO("cols " << cols << " offset " << offset << " row " << r);
                REQUIRE(mean[size_t(r)] == Approx(mu).epsilon(1e-6).margin(1e-6));
                REQUIRE(rstd[size_t(r)] == Approx(rs).epsilon(1e-4));
                for (int64_t j = 0; j < cols; ++j)
                    REQUIRE(y[size_t(r * ldy + j)] ==
                            Approx(yd[size_t(j)]).margin(2e-4 * (std::fabs(g[j]) + 1)));
            }
        }
    }
}

TEST_CASE("layernorm in place (y aliases x), many rows (parallel path)", "[norm]") {
    const int64_t rows = 301, cols = 129;
    auto x = randn(size_t(rows * cols), 7);
    const auto g = randn(size_t(cols), 8), b = randn(size_t(cols), 9);
    const auto x0 = x;
    layernorm(x.data(), cols, rows, cols, g.data(), b.data(), 1e-6f, x.data(), cols);
    for (int64_t r = 0; r < rows; ++r) {
        std::vector<double> xd(x0.begin() + r * cols, x0.begin() + (r + 1) * cols);
        const auto yd = ln_row(xd.data(), cols, g.data(), b.data(), 1e-6);
        for (int64_t j = 0; j < cols; ++j)
            REQUIRE(x[size_t(r * cols + j)] == Approx(yd[size_t(j)]).margin(1e-4));
    }
}

TEST_CASE("layernorm into QuantizedRows: the rows of its float output, with and without y",
          "[norm]") {
    for (Isa isa : available_isas()) {
        set_isa(isa);
        std::vector<Precision> forms{Precision::int8};
        if (bf16_dot_available()) forms.push_back(Precision::bf16);
        for (Precision form : forms)
            for (int64_t cols : {int64_t(7), int64_t(771)}) {
                INFO("isa " << isa_name(isa) << " form " << precision_name(form) << " cols " << cols);
                const int64_t rows = 301, ldx = cols + 3;  // 301 x 771: the parallel path
                const auto x = randn(size_t(rows * ldx), uint32_t(cols), 3.0f, 2.0f);
                const auto g = randn(size_t(cols), 2), b = randn(size_t(cols), 3);
                std::vector<float> y(size_t(rows * cols)), y2(size_t(rows * cols));
                layernorm(x.data(), ldx, rows, cols, g.data(), b.data(), 1e-6f, y.data(), cols);
                QuantizedRows want(rows, cols, form), with_y(rows, cols, form),
                    without_y(rows, cols, form);
                want.set_rows(0, rows, y.data(), cols);
                layernorm(x.data(), ldx, rows, cols, g.data(), b.data(), 1e-6f, y2.data(), cols,
                          with_y);
                layernorm(x.data(), ldx, rows, cols, g.data(), b.data(), 1e-6f, nullptr, 0,
                          without_y);
                REQUIRE(y2 == y);
                const int bytes = form == Precision::bf16
                                      ? 2
                                      : detail::i8_rows_bytes(detail::active_kernels().i8_rows);
                for (const QuantizedRows* q : {&with_y, &without_y})
                    for (int64_t r = 0; r < rows; ++r) {
                        const auto* a = static_cast<const uint8_t*>(want.row(r));
                        const auto* c = static_cast<const uint8_t*>(q->row(r));
                        REQUIRE(std::equal(a, a + want.ld() * bytes, c));
                        if (form == Precision::int8) REQUIRE(want.scales()[r] == q->scales()[r]);
                    }
            }
    }
}

TEST_CASE("layernorm_backward matches finite differences of the forward", "[norm]") {
    for (int64_t cols : {1, 5, 64, 333}) {
        const int64_t rows = 3, ld = cols + 2;
        const double eps = 1e-5;
        const auto x = randn(size_t(rows * ld), uint32_t(10 + cols), 0.5f, 1.5f);
        const auto g = randn(size_t(cols), 11), b = randn(size_t(cols), 12);
        const auto dy = randn(size_t(rows * ld), 13);
        std::vector<float> mean(rows), rstd(rows), y(size_t(rows * ld));
        layernorm(x.data(), ld, rows, cols, g.data(), b.data(), float(eps), y.data(), ld,
                  mean.data(), rstd.data());
        std::vector<float> dx(size_t(rows * ld), NAN);
        layernorm_backward(x.data(), ld, rows, cols, g.data(), mean.data(), rstd.data(),
                           dy.data(), ld, dx.data(), ld);
        for (int64_t r = 0; r < rows; ++r) {
            std::vector<double> xd(x.begin() + r * ld, x.begin() + r * ld + cols);
            // L(x) = sum dy * y(x); dL/dx_j by central differences in double.
            auto loss = [&](const std::vector<double>& v) {
                const auto yv = ln_row(v.data(), cols, g.data(), b.data(), eps);
                double s = 0;
                for (int64_t j = 0; j < cols; ++j) s += double(dy[size_t(r * ld + j)]) * yv[size_t(j)];
                return s;
            };
            for (int64_t j = 0; j < cols; ++j) {
                const double h = 1e-5;
                auto xp = xd, xm = xd;
                xp[size_t(j)] += h;
                xm[size_t(j)] -= h;
                const double fd = (loss(xp) - loss(xm)) / (2 * h);
                INFO("cols " << cols << " row " << r << " col " << j);
                REQUIRE(dx[size_t(r * ld + j)] == Approx(fd).margin(1e-4).epsilon(1e-3));
            }
        }
    }
}

TEST_CASE("layernorm_backward in place (dx aliases dy)", "[norm]") {
    const int64_t rows = 4, cols = 17;
    const auto x = randn(size_t(rows * cols), 20), g = randn(size_t(cols), 21),
               b = randn(size_t(cols), 22);
    auto dy = randn(size_t(rows * cols), 23);
    std::vector<float> y(x.size()), mean(rows), rstd(rows), dx(x.size());
    layernorm(x.data(), cols, rows, cols, g.data(), b.data(), 1e-5f, y.data(), cols, mean.data(),
              rstd.data());
    layernorm_backward(x.data(), cols, rows, cols, g.data(), mean.data(), rstd.data(), dy.data(),
                       cols, dx.data(), cols);
    layernorm_backward(x.data(), cols, rows, cols, g.data(), mean.data(), rstd.data(), dy.data(),
                       cols, dy.data(), cols);
    for (size_t i = 0; i < dx.size(); ++i) REQUIRE(dy[i] == dx[i]);
}
