// linear() and gemm() against naive double-precision products, on every ISA this CPU has.
#include <catch2/catch.hpp>

#include <array>
#include <bit>
#include <cmath>
#include <random>
#include <vector>

#include "core/bf16.hpp"
#include "kernels/dispatch.hpp"
#include "kernels/gemm.hpp"
#include "kernels/microkernels.hpp"
#include "tests/unit/test_util.hpp"
#include "kernels/scratch.hpp"

using namespace nemo::kernels;
using test_util::act_ref;

namespace {

std::vector<float> random_vec(size_t n, std::mt19937& rng, float lo = -1.0f, float hi = 1.0f) {
    std::uniform_real_distribution<float> dist(lo, hi);
    std::vector<float> v(n);
    for (float& x : v) x = dist(rng);
    return v;
}

// Each reference entry carries the magnitude of what was summed into it (sum |a b| +
// |bias| + |residual| ...): float accumulation errs by about u sqrt(k) of that magnitude
// (random-walk rounding, u = 6e-8), so the error is measured against it, not against
// |ref|, which cancellation can make arbitrarily small.
struct Ref {
    std::vector<double> val, mag;
    explicit Ref(size_t n) : val(n), mag(n) {}
};

double rel_err(const Ref& ref, const float* got, int64_t m, int64_t n, int64_t ld) {
    double num = 0, den = 0;
    for (int64_t i = 0; i < m; ++i)
        for (int64_t j = 0; j < n; ++j) {
            const size_t e = size_t(i * n + j);
            const double d = got[i * ld + j] - ref.val[e];
            num += d * d;
            den += ref.mag[e] * ref.mag[e];
        }
    return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

// 4 u sqrt(k) for the sums, plus 1e-6 for the erf of the GELU epilogue.
double tolerance(int64_t k) { return 4 * 6e-8 * std::sqrt(double(k) + 1.0) + 1e-6; }

const int64_t kSizes[] = {1, 3, 17, 33, 65};

}  // namespace

TEST_CASE("linear matches a double reference for every epilogue, size and ISA", "[gemm]") {
    std::mt19937 rng(7);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (int64_t m : kSizes)
            for (int64_t n : kSizes)
                for (int64_t k : {int64_t(1), int64_t(17), int64_t(65), int64_t(400), int64_t(801)})
                    for (Epilogue ep : {Epilogue::none, Epilogue::relu, Epilogue::gelu,
                                        Epilogue::leaky_relu})
                        for (bool with_bias : {false, true})
                            for (bool with_res : {false, true}) {
                                INFO("isa " << isa_name(isa) << " m " << m << " n " << n
                                            << " k " << k << " ep " << int(ep) << " bias "
                                            << with_bias << " res " << with_res);
                                const int64_t ldx = k + 3, ldy = n + 5, ldr = n + 2;
                                auto x = random_vec(size_t(m * ldx), rng);
                                auto w = random_vec(size_t(n * k), rng);
                                auto b = random_vec(size_t(n), rng);
                                auto r = random_vec(size_t(m * ldr), rng);
                                std::vector<float> y(size_t(m * ldy), 123.0f);
                                const PackedWeights pw = PackedWeights::pack(w.data(), n, k);
                                linear(x.data(), m, ldx, pw, with_bias ? b.data() : nullptr,
                                       y.data(), ldy, ep, with_res ? r.data() : nullptr, ldr);
                                Ref ref(size_t(m * n));
                                for (int64_t i = 0; i < m; ++i)
                                    for (int64_t j = 0; j < n; ++j) {
                                        double s = with_bias ? b[j] : 0.0, g = std::fabs(s);
                                        for (int64_t p = 0; p < k; ++p) {
                                            s += double(x[i * ldx + p]) * w[j * k + p];
                                            g += std::fabs(double(x[i * ldx + p]) * w[j * k + p]);
                                        }
                                        s = act_ref(ep, s);
                                        if (with_res) {
                                            s += r[i * ldr + j];
                                            g += std::fabs(r[i * ldr + j]);
                                        }
                                        ref.val[size_t(i * n + j)] = s;
                                        ref.mag[size_t(i * n + j)] = g;
                                    }
                                CHECK(rel_err(ref, y.data(), m, n, ldy) <= tolerance(k));
                                // Padding columns between n and ldy stay untouched.
                                for (int64_t i = 0; i < m; ++i)
                                    for (int64_t j = n; j < ldy; ++j)
                                        REQUIRE(y[i * ldy + j] == 123.0f);
                            }
    }
}

TEST_CASE("PackedWeights::transposed packs W^T exactly (linear with it is x W)", "[gemm]") {
    std::mt19937 rng(13);
    for (int64_t n : {int64_t(1), int64_t(31), int64_t(33), int64_t(70)})
        for (int64_t k : {int64_t(1), int64_t(17), int64_t(65)}) {
            INFO("n " << n << " k " << k);
            const auto w = random_vec(size_t(n * k), rng);
            const PackedWeights t = PackedWeights::pack(w.data(), n, k).transposed();
            REQUIRE((t.n() == k && t.k() == n));
            // Packing is a copy, so the transpose of the pack equals the pack of the transpose.
            std::vector<float> wt(size_t(n * k));
            for (int64_t j = 0; j < n; ++j)
                for (int64_t p = 0; p < k; ++p) wt[size_t(p * n + j)] = w[size_t(j * k + p)];
            const PackedWeights direct = PackedWeights::pack(wt.data(), k, n);
            const int64_t floats = (k + kPanel - 1) / kPanel * kPanel * n;
            REQUIRE(std::equal(t.data(), t.data() + floats, direct.data()));
        }
}

namespace {

std::vector<float> rounded_bf16(std::vector<float> v) {
    for (float& x : v) x = nemo::bf16_to_f32(nemo::f32_to_bf16(x));
    return v;
}

}  // namespace

TEST_CASE("bf16 rounding is to nearest even, NaN stays NaN", "[gemm]") {
    using nemo::f32_to_bf16;
    CHECK(f32_to_bf16(1.0f) == 0x3f80);
    CHECK(f32_to_bf16(std::bit_cast<float>(0x3f808000u)) == 0x3f80);  // tie, even stays
    CHECK(f32_to_bf16(std::bit_cast<float>(0x3f818000u)) == 0x3f82);  // tie, odd goes up
    CHECK(f32_to_bf16(std::bit_cast<float>(0x3f808001u)) == 0x3f81);  // above the tie
    CHECK(f32_to_bf16(std::bit_cast<float>(0x7f7fffffu)) == 0x7f80);  // FLT_MAX -> inf
    CHECK(std::isnan(nemo::bf16_to_f32(f32_to_bf16(std::nanf("")))));
    CHECK(std::isnan(nemo::bf16_to_f32(f32_to_bf16(std::bit_cast<float>(0x7f800001u)))));
    CHECK(nemo::is_bf16_exact(-0.375f));
    CHECK_FALSE(nemo::is_bf16_exact(0.1f));
}

// Weights that are bf16 values are stored as bf16 panels and widened exactly in the
// kernel (f32 arithmetic); Precision::bf16 rounds the weights and, on CPUs with a bf16 dot
// product, the activations. Each is checked against a double product of exactly the
// operands the kernel multiplies.
TEST_CASE("linear with bf16 panels matches a double reference of the rounded operands",
          "[gemm][bf16]") {
    std::mt19937 rng(17);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        const bool bf16_dot = detail::active_kernels().tile_bf16 != nullptr;
        for (Precision prec : {Precision::f32, Precision::bf16})
            for (int64_t m : {int64_t(1), int64_t(15), int64_t(33)})
                for (int64_t n : {int64_t(1), int64_t(17), int64_t(65)})
                    for (int64_t k : {int64_t(1), int64_t(2), int64_t(17), int64_t(400),
                                      int64_t(801), int64_t(1537)})
                        for (Epilogue ep : {Epilogue::none, Epilogue::gelu}) {
                            const bool with_res = (m + n + k) % 2 == 0;
                            INFO("isa " << isa_name(isa) << " precision " << precision_name(prec)
                                        << " m " << m << " n " << n << " k " << k << " ep "
                                        << int(ep) << " res " << with_res);
                            const int64_t ldx = k + 3, ldy = n + 5;
                            auto x = random_vec(size_t(m * ldx), rng);
                            auto w = random_vec(size_t(n * k), rng);
                            if (prec == Precision::f32) w = rounded_bf16(w);  // exact storage
                            auto b = random_vec(size_t(n), rng);
                            auto r = random_vec(size_t(m * ldy), rng);
                            std::vector<float> y(size_t(m * ldy), 123.0f);
                            const PackedWeights pw = PackedWeights::pack(w.data(), n, k, prec);
                            REQUIRE(pw.bf16_storage());
                            REQUIRE(pw.bytes() == size_t((n + 31) / 32 * 32 * ((k + 1) / 2 * 2) * 2));
                            linear(x.data(), m, ldx, pw, b.data(), y.data(), ldy, ep,
                                   with_res ? r.data() : nullptr, ldy);
                            const auto wr = rounded_bf16(w);
                            const auto xr = prec == Precision::bf16 && bf16_dot ? rounded_bf16(x) : x;
                            Ref ref(size_t(m * n));
                            for (int64_t i = 0; i < m; ++i)
                                for (int64_t j = 0; j < n; ++j) {
                                    double s = b[j], g = std::fabs(b[j]);
                                    for (int64_t p = 0; p < k; ++p) {
                                        const double t = double(xr[i * ldx + p]) * wr[j * k + p];
                                        s += t;
                                        g += std::fabs(t);
                                    }
                                    s = act_ref(ep, s);
                                    if (with_res) {
                                        s += r[i * ldy + j];
                                        g += std::fabs(r[i * ldy + j]);
                                    }
                                    ref.val[size_t(i * n + j)] = s;
                                    ref.mag[size_t(i * n + j)] = g;
                                }
                            CHECK(rel_err(ref, y.data(), m, n, ldy) <= tolerance(k));
                            for (int64_t i = 0; i < m; ++i)
                                for (int64_t j = n; j < ldy; ++j) REQUIRE(y[i * ldy + j] == 123.0f);
                        }
    }
}

TEST_CASE("bf16 storage of bf16 values gives the f32 panels' results bit for bit",
          "[gemm][bf16]") {
    std::mt19937 rng(19);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (int64_t k : {int64_t(7), int64_t(768), int64_t(1001), int64_t(1540)}) {
            INFO("isa " << isa_name(isa) << " k " << k);
            const int64_t m = 29, n = 70;
            const auto x = random_vec(size_t(m * k), rng);
            auto w = rounded_bf16(random_vec(size_t(n * k), rng));
            const PackedWeights exact = PackedWeights::pack(w.data(), n, k);
            // One weight off the bf16 grid keeps the whole matrix in f32 panels; it only
            // enters the last column, so the other columns must agree exactly.
            w.back() = std::nextafter(w.back(), 2.0f);
            const PackedWeights f32 = PackedWeights::pack(w.data(), n, k);
            REQUIRE(exact.bf16_storage());
            REQUIRE_FALSE(f32.bf16_storage());
            if (k % 2 == 0) REQUIRE(exact.bytes() * 2 == f32.bytes());  // odd k pads a row
            std::vector<float> y1(size_t(m * n)), y2(size_t(m * n));
            linear(x.data(), m, k, exact, nullptr, y1.data(), n, Epilogue::gelu);
            linear(x.data(), m, k, f32, nullptr, y2.data(), n, Epilogue::gelu);
            for (int64_t i = 0; i < m; ++i)
                for (int64_t j = 0; j + 1 < n; ++j)
                    REQUIRE(y1[size_t(i * n + j)] == y2[size_t(i * n + j)]);
        }
    }
}

TEST_CASE("PackedWeights::transposed keeps bf16 panels exact, with f32 arithmetic", "[gemm][bf16]") {
    std::mt19937 rng(23);
    for (Precision prec : {Precision::f32, Precision::bf16})
        for (int64_t n : {int64_t(1), int64_t(33), int64_t(70)})
            for (int64_t k : {int64_t(1), int64_t(17), int64_t(66)}) {
                INFO("precision " << precision_name(prec) << " n " << n << " k " << k);
                auto w = random_vec(size_t(n * k), rng);
                if (prec == Precision::f32) w = rounded_bf16(w);
                const PackedWeights t = PackedWeights::pack(w.data(), n, k, prec).transposed();
                REQUIRE((t.bf16_storage() && t.precision() == Precision::f32));
                const auto wr = rounded_bf16(w);
                std::vector<float> wt(size_t(n * k));
                for (int64_t j = 0; j < n; ++j)
                    for (int64_t p = 0; p < k; ++p) wt[size_t(p * n + j)] = wr[size_t(j * k + p)];
                const PackedWeights direct = PackedWeights::pack(wt.data(), k, n);
                REQUIRE(direct.bf16_storage());
                REQUIRE(t.bytes() == direct.bytes());
                REQUIRE(std::equal(t.data16(), t.data16() + t.bytes() / 2, direct.data16()));
            }
}

TEST_CASE("linear adds an in-place residual (residual == y)", "[gemm]") {
    std::mt19937 rng(11);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (int64_t k : {int64_t(5), int64_t(300), int64_t(1000)})
            for (Epilogue ep : {Epilogue::none, Epilogue::gelu}) {
                INFO("isa " << isa_name(isa) << " k " << k << " ep " << int(ep));
                const int64_t m = 37, n = 70, ld = 75;
                auto x = random_vec(size_t(m * k), rng);
                auto w = random_vec(size_t(n * k), rng);
                auto b = random_vec(size_t(n), rng);
                auto y = random_vec(size_t(m * ld), rng);
                const std::vector<float> y0 = y;
                const PackedWeights pw = PackedWeights::pack(w.data(), n, k);
                linear(x.data(), m, k, pw, b.data(), y.data(), ld, ep, y.data(), ld);
                Ref ref(size_t(m * n));
                for (int64_t i = 0; i < m; ++i)
                    for (int64_t j = 0; j < n; ++j) {
                        double s = b[j], g = std::fabs(b[j]) + std::fabs(y0[i * ld + j]);
                        for (int64_t p = 0; p < k; ++p) {
                            s += double(x[i * k + p]) * w[j * k + p];
                            g += std::fabs(double(x[i * k + p]) * w[j * k + p]);
                        }
                        ref.val[size_t(i * n + j)] = act_ref(ep, s) + y0[i * ld + j];
                        ref.mag[size_t(i * n + j)] = g;
                    }
                CHECK(rel_err(ref, y.data(), m, n, ld) <= tolerance(k));
            }
    }
}

namespace {

// The bytes of row i of q (its ld() elements, padding included).
std::vector<uint8_t> row_bytes(const QuantizedRows& q, int64_t i) {
    const int bytes = q.form() == Precision::bf16
                          ? 2
                          : detail::i8_rows_bytes(detail::active_kernels().i8_rows);
    const auto* p = static_cast<const uint8_t*>(q.row(i));
    return {p, p + q.ld() * bytes};
}

// Every row and scale of a and b equal bit for bit.
void require_same_rows(const QuantizedRows& a, const QuantizedRows& b) {
    REQUIRE(a.m() == b.m());
    for (int64_t i = 0; i < a.m(); ++i) {
        INFO("row " << i);
        REQUIRE(row_bytes(a, i) == row_bytes(b, i));
        if (a.form() == Precision::int8)
            REQUIRE(std::bit_cast<uint32_t>(a.scales()[i]) == std::bit_cast<uint32_t>(b.scales()[i]));
    }
}

}  // namespace

TEST_CASE("rows made by their producer give linear()'s own results bit for bit (int8, bf16)",
          "[gemm][bf16]") {
    std::mt19937 rng(23);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        std::vector<Precision> forms{Precision::int8};
        if (bf16_dot_available()) forms.push_back(Precision::bf16);
        for (Precision form : forms)
            // 250 rows: several row blocks; k 801 > 768: the bf16 product runs in K blocks.
            for (int64_t m : {int64_t(1), int64_t(250)})
                for (int64_t k : {int64_t(7), int64_t(801)}) {
                    INFO("isa " << isa_name(isa) << " form " << precision_name(form) << " m " << m
                                << " k " << k);
                    const int64_t n = 70, ldx = k + 3, ld = n + 5;
                    auto x = random_vec(size_t(m * ldx), rng);
                    auto w = random_vec(size_t(n * k), rng);
                    auto w2 = random_vec(size_t(33 * n), rng);
                    auto b = random_vec(size_t(n), rng);
                    const PackedWeights pw = PackedWeights::pack(w.data(), n, k, form);
                    const PackedWeights pw2 = PackedWeights::pack(w2.data(), 33, n, form);
                    REQUIRE(rows_form(pw) == form);
                    QuantizedRows xq(m, k, form);
                    xq.set_rows(0, m, x.data(), ldx);
                    if (form == Precision::bf16)  // the rounding to nearest even, a zero past k
                        for (int64_t i = 0; i < m; ++i) {
                            const auto* r = static_cast<const uint16_t*>(xq.row(i));
                            for (int64_t p = 0; p < k; ++p)
                                REQUIRE(r[p] == nemo::f32_to_bf16(x[size_t(i * ldx + p)]));
                            REQUIRE(xq.ld() == (k + 1) / 2 * 2);
                            if (k % 2) REQUIRE(r[k] == 0);
                        }
                    // Into floats, with an in-place residual: as linear() from floats.
                    auto y0 = random_vec(size_t(m * ld), rng);
                    std::vector<float> y1 = y0, y2 = y0;
                    linear(x.data(), m, ldx, pw, b.data(), y1.data(), ld, Epilogue::none,
                           y1.data(), ld);
                    linear(xq, pw, b.data(), y2.data(), ld, Epilogue::none, y2.data(), ld);
                    REQUIRE(y1 == y2);
                    // Into rows (fc1 -> fc2): the rows of linear()'s GELU output, made by
                    // set_rows, and the next product from them.
                    std::vector<float> h(size_t(m * n));
                    linear(x.data(), m, ldx, pw, b.data(), h.data(), n, Epilogue::gelu);
                    QuantizedRows want(m, n, form), got(m, n, form);
                    want.set_rows(0, m, h.data(), n);
                    linear(xq, pw, b.data(), Epilogue::gelu, got);
                    require_same_rows(want, got);
                    std::vector<float> z1(size_t(m * 33)), z2(size_t(m * 33));
                    linear(h.data(), m, n, pw2, nullptr, z1.data(), 33);
                    linear(got, pw2, nullptr, z2.data(), 33);
                    REQUIRE(z1 == z2);
                }
    }
}

TEST_CASE("QuantizedRows refuses weights of another form and a bf16 form without bf16 dot products",
          "[gemm][bf16]") {
    std::mt19937 rng(29);
    auto w = random_vec(size_t(40 * 16), rng);
    auto x = random_vec(size_t(3 * 16), rng);
    std::vector<float> y(size_t(3 * 40));
    for (Isa isa : available_isas()) {
        set_isa(isa);
        INFO("isa " << isa_name(isa));
        QuantizedRows xq(3, 16, Precision::int8);
        xq.set_rows(0, 3, x.data(), 16);
        const PackedWeights f32 = PackedWeights::pack(w.data(), 40, 16);
        REQUIRE(rows_form(f32) == Precision::f32);
        REQUIRE_THROWS_WITH(linear(xq, f32, nullptr, y.data(), 40),
                            Catch::Contains("int8 rows for weights that take f32 rows"));
        const PackedWeights bf16 = PackedWeights::pack(w.data(), 40, 16, Precision::bf16);
        REQUIRE(rows_form(bf16) == (bf16_dot_available() ? Precision::bf16 : Precision::f32));
        if (!bf16_dot_available())
            REQUIRE_THROWS_WITH(QuantizedRows(3, 16, Precision::bf16),
                                Catch::Contains("no bf16 rows on this CPU"));
    }
}

TEST_CASE("gemm matches a double reference for transposes, strides, alpha and beta",
          "[gemm]") {
    std::mt19937 rng(3);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (bool ta : {false, true})
            for (bool tb : {false, true})
                for (int64_t m : kSizes)
                    for (int64_t n : kSizes)
                        for (int64_t k : {int64_t(1), int64_t(33), int64_t(500)})
                            for (float beta : {0.0f, 1.0f, -0.5f}) {
                                INFO("isa " << isa_name(isa) << " ta " << ta << " tb " << tb
                                            << " m " << m << " n " << n << " k " << k
                                            << " beta " << beta);
                                const float alpha = 0.75f;
                                const int64_t lda = (ta ? m : k) + 2, ldb = (tb ? k : n) + 3,
                                              ldc = n + 4;
                                auto a = random_vec(size_t((ta ? k : m) * lda), rng);
                                auto b = random_vec(size_t((tb ? n : k) * ldb), rng);
                                auto c = random_vec(size_t(m * ldc), rng);
                                if (beta == 0.0f)  // must not be read: NaN would show
                                    std::fill(c.begin(), c.end(), std::nanf(""));
                                const std::vector<float> c0 = c;
                                gemm(ta, tb, m, n, k, alpha, a.data(), lda, b.data(), ldb, beta,
                                     c.data(), ldc);
                                Ref ref(size_t(m * n));
                                for (int64_t i = 0; i < m; ++i)
                                    for (int64_t j = 0; j < n; ++j) {
                                        double s = 0, g = 0;
                                        for (int64_t p = 0; p < k; ++p) {
                                            const double t =
                                                double(ta ? a[p * lda + i] : a[i * lda + p]) *
                                                (tb ? b[j * ldb + p] : b[p * ldb + j]);
                                            s += t;
                                            g += std::fabs(t);
                                        }
                                        const double cb =
                                            beta == 0.0f ? 0.0 : beta * double(c0[i * ldc + j]);
                                        ref.val[size_t(i * n + j)] = alpha * s + cb;
                                        ref.mag[size_t(i * n + j)] = alpha * g + std::fabs(cb);
                                    }
                                CHECK(rel_err(ref, c.data(), m, n, ldc) <= tolerance(k));
                            }
    }
}

TEST_CASE("gemm with k == 0 scales C by beta", "[gemm]") {
    std::vector<float> c = {1, 2, 3, 4};
    gemm(false, false, 2, 2, 0, 1.0f, nullptr, 1, nullptr, 2, 0.5f, c.data(), 2);
    CHECK(c == std::vector<float>{0.5f, 1.0f, 1.5f, 2.0f});
    gemm(false, false, 2, 2, 0, 1.0f, nullptr, 1, nullptr, 2, 0.0f, c.data(), 2);
    CHECK(c == std::vector<float>{0, 0, 0, 0});
}

// Loading releases the scratch after its one-off packs (Model::build); later products must
// grow it again. Small integers: every sum is exact, on every ISA.
TEST_CASE("gemm after release_scratch computes from a fresh scratch", "[gemm]") {
    const int64_t m = 5, n = 37, k = 11;
    std::vector<float> a(size_t(m * k)), b(size_t(k * n));
    for (size_t i = 0; i < a.size(); ++i) a[i] = float(int(i % 7) - 3);
    for (size_t i = 0; i < b.size(); ++i) b[i] = float(int(i % 5) - 2);
    std::vector<double> want(size_t(m * n), 0.0);
    for (int64_t i = 0; i < m; ++i)
        for (int64_t j = 0; j < n; ++j)
            for (int64_t p = 0; p < k; ++p)
                want[size_t(i * n + j)] += double(a[size_t(i * k + p)]) * b[size_t(p * n + j)];
    for (Isa isa : available_isas()) {
        set_isa(isa);
        INFO("isa " << isa_name(isa));
        for (int round = 0; round < 2; ++round) {
            release_scratch();
            std::vector<float> c(size_t(m * n), std::nanf(""));
            gemm(false, false, m, n, k, 1.0f, a.data(), k, b.data(), n, 0.0f, c.data(), n);
            for (size_t e = 0; e < c.size(); ++e) REQUIRE(double(c[e]) == want[e]);
        }
    }
}

// Nothing sets flush-to-zero (x86 MXCSR, AArch64 FPCR): subnormal inputs and results
// count on every ISA, as in the reference. Sums of equal powers of two are exact.
TEST_CASE("gemm keeps subnormal inputs and products on every ISA", "[gemm]") {
    const int64_t m = 7, n = 20, k = 8;
    for (Isa isa : available_isas()) {
        set_isa(isa);
        // {a, b, k a b}: subnormal products 2^-140; a subnormal input 2^-130 times 2^4.
        for (auto [av, bv, want] : {std::array{0x1p-70f, 0x1p-70f, 0x1p-137f},
                                    std::array{0x1p-130f, 0x1p4f, 0x1p-123f}}) {
            INFO("isa " << isa_name(isa) << " a " << av << " b " << bv);
            const std::vector<float> a(size_t(m * k), av), b(size_t(k * n), bv);
            std::vector<float> c(size_t(m * n), 1.0f);
            gemm(false, false, m, n, k, 1.0f, a.data(), k, b.data(), n, 0.0f, c.data(), n);
            for (float v : c) REQUIRE(v == want);
        }
    }
}

TEST_CASE("vectorised erf matches std::erf to 1e-6 relative on every ISA", "[gemm][erf]") {
    std::vector<float> x;
    for (float v = -6.0f; v <= 6.0f; v += 1.0f / 4096.0f) x.push_back(v);
    for (float v : {1e-30f, -1e-20f, 1e-8f, 0.0f, -0.0f, 3.999f, 4.0f, 4.001f, 50.0f, -1e30f})
        x.push_back(v);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        std::vector<float> y(x.size());
        // Odd length exercises the masked tail.
        nemo::kernels::detail::active_kernels().erf(x.data(), y.data(), int64_t(x.size()));
        double worst = 0;
        for (size_t i = 0; i < x.size(); ++i) {
            const double ref = std::erf(double(x[i]));
            const double err = ref == 0 ? std::fabs(double(y[i])) : std::fabs(y[i] - ref) / std::fabs(ref);
            worst = std::max(worst, err);
        }
        INFO("isa " << isa_name(isa) << " worst relative error " << worst);
        CHECK(worst <= 1e-6);
        float nan_in = std::nanf(""), nan_out = 0;
        nemo::kernels::detail::active_kernels().erf(&nan_in, &nan_out, 1);
        CHECK(std::isnan(nan_out));
    }
}
