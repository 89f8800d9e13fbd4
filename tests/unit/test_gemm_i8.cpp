// The int8 kernels of every ISA this CPU has: tile_i8 against naive integer sums (and the
// generic tile bit for bit), quantize_i8 against the generic quantizer bit for bit, and
// linear() with Precision::int8 weights against a double product of the same quantized
// values.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "kernels/dispatch.hpp"
#include "kernels/gemm.hpp"
#include "kernels/microkernels.hpp"
#include "tests/unit/test_util.hpp"

using namespace nemo::kernels;
using test_util::act_ref;
using detail::I8Rows;
using detail::IsaKernels;

namespace {

// Restores the ISA a test case started with.
struct IsaGuard {
    Isa before = active_isa();
    ~IsaGuard() { set_isa(before); }
};

// Rows of q values (kp = i8_panel_k(k) each, zeros past k) in `form`, as quantize_i8
// writes them.
std::vector<uint8_t> encode_rows(const std::vector<int>& q, int64_t m, int64_t kp, I8Rows form) {
    const int bytes = detail::i8_rows_bytes(form);
    std::vector<uint8_t> out(size_t(m * kp * bytes));
    for (int64_t i = 0; i < m * kp; ++i) {
        if (form == I8Rows::s16) {
            const int16_t v = int16_t(q[size_t(i)]);
            std::memcpy(out.data() + 2 * i, &v, 2);
        } else {
            out[size_t(i)] = uint8_t(form == I8Rows::u8 ? q[size_t(i)] + 128 : q[size_t(i)]);
        }
    }
    return out;
}

// One int8 panel (kp x kPanel, layout of kernels/microkernels.hpp) of B(p, j) = b[p * 32 + j]
// and its column sums.
struct Panel {
    std::vector<int8_t> data;
    std::vector<int32_t> colsum;
};
Panel make_panel(const std::vector<int>& b, int64_t kp) {
    Panel p{std::vector<int8_t>(size_t(kp * kPanel)), std::vector<int32_t>(kPanel)};
    for (int64_t k = 0; k < kp; ++k)
        for (int j = 0; j < kPanel; ++j) {
            const int v = b[size_t(k * kPanel + j)];
            p.data[size_t((k / 4) * 4 * kPanel + 4 * j + k % 4)] = int8_t(v);
            p.colsum[size_t(j)] += v;
        }
    return p;
}

// tile_i8 of table K on m x kc q values of A and kc x 32 of B (values past kc are made
// zero), in row blocks of K.mr_i8, scales 1, no epilogue: the output is the int32 sums as
// floats.
std::vector<float> run_tile(const IsaKernels& K, const std::vector<int>& a_in,
                            const std::vector<int>& b_in, int m, int n, int64_t kc) {
    const int64_t kp = detail::i8_panel_k(kc);
    std::vector<int> a(size_t(m * kp), 0), b(size_t(kp * kPanel), 0);
    for (int r = 0; r < m; ++r)
        for (int64_t p = 0; p < kc; ++p) a[size_t(r * kp + p)] = a_in[size_t(r * kc + p)];
    std::copy(b_in.begin(), b_in.begin() + kc * kPanel, b.begin());
    const auto rows = encode_rows(a, m, kp, K.i8_rows);
    const Panel panel = make_panel(b, kp);
    const std::vector<float> ones(kPanel, 1.0f);
    const int ldc = n + 3;
    std::vector<float> c(size_t(m * ldc), -7.0f);
    for (int r0 = 0; r0 < m; r0 += K.mr_i8) {
        detail::TileArgs t;
        t.kc = kc;
        t.a8 = rows.data() + r0 * kp * detail::i8_rows_bytes(K.i8_rows);
        t.a8_rstride = kp;
        t.i8_form = K.i8_rows;
        t.b8 = panel.data.data();
        t.a_scale = ones.data();
        t.b_scale = ones.data();
        t.b_colsum = panel.colsum.data();
        t.c = c.data() + r0 * ldc;
        t.ldc = ldc;
        t.m = std::min(K.mr_i8, m - r0);
        t.n = n;
        K.tile_i8(t);
    }
    for (int r = 0; r < m; ++r)  // columns past n stay untouched
        for (int j = n; j < ldc; ++j) REQUIRE(c[size_t(r * ldc + j)] == -7.0f);
    std::vector<float> out(size_t(m * n));
    for (int r = 0; r < m; ++r)
        for (int j = 0; j < n; ++j) out[size_t(r * n + j)] = c[size_t(r * ldc + j)];
    return out;
}

void check_tile(const IsaKernels& K, const std::vector<int>& a, const std::vector<int>& b, int m,
                int n, int64_t kc) {
    INFO("isa " << isa_name(K.isa) << " m " << m << " n " << n << " kc " << kc);
    const auto got = run_tile(K, a, b, m, n, kc);
    const auto generic = run_tile(detail::generic_kernels(), a, b, m, n, kc);
    for (int r = 0; r < m; ++r)
        for (int j = 0; j < n; ++j) {
            int64_t sum = 0;
            for (int64_t p = 0; p < kc; ++p)
                sum += int64_t(a[size_t(r * kc + p)]) * b[size_t(p * kPanel + j)];
            REQUIRE(std::abs(sum) < (int64_t(1) << 24));  // exact as a float
            INFO("r " << r << " j " << j);
            REQUIRE(got[size_t(r * n + j)] == float(sum));
            REQUIRE(std::memcmp(&got[size_t(r * n + j)], &generic[size_t(r * n + j)], 4) == 0);
        }
}

std::vector<int> random_ints(size_t n, std::mt19937& rng, int lo, int hi) {
    std::uniform_int_distribution<int> d(lo, hi);
    std::vector<int> v(n);
    for (int& x : v) x = d(rng);
    return v;
}

std::vector<float> random_vec(size_t n, std::mt19937& rng, float lo = -1.0f, float hi = 1.0f) {
    std::uniform_real_distribution<float> d(lo, hi);
    std::vector<float> v(n);
    for (float& x : v) x = d(rng);
    return v;
}

const int64_t kKcs[] = {1, 3, 4, 5, 7, 8, 63, 257, 768, 1021};

}  // namespace

// aarch64 builds run these tests under qemu twice (tests/CMakeLists.txt): with its "max"
// CPU, which has dotprod, and as a Cortex-A53, which has not; NEMO_EXPECT_DOTPROD says
// which, so the tests below ran the SDOT kernels, or the generic int8 path, for certain.
TEST_CASE("int8: the dot-product ISA is there exactly when expected", "[int8]") {
    const auto isas = available_isas();
    const bool dot = std::find(isas.begin(), isas.end(), Isa::neon_dotprod) != isas.end();
#if defined(__aarch64__)
    if (const char* e = std::getenv("NEMO_EXPECT_DOTPROD")) CHECK(dot == (std::string(e) == "1"));
    if (!dot) CHECK(available_isas().back() == Isa::neon);
#else
    CHECK(!dot);
#endif
}

TEST_CASE("int8: tile_i8 of every ISA equals the integer sums and the generic tile", "[int8]") {
    IsaGuard guard;
    std::mt19937 rng(3);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        const IsaKernels& K = detail::active_kernels();
        for (int64_t kc : kKcs) {
            const auto a = random_ints(size_t(K.mr_i8 * kc), rng, -128, 127);
            const auto b = random_ints(size_t(kc * kPanel), rng, -128, 127);
            for (int m = 1; m <= K.mr_i8; ++m)
                for (int n : {1, 3, 7, 8, 9, 16, 17, 25, 31, 32}) check_tile(K, a, b, m, n, kc);
        }
    }
}

// The ends of int8 (quantized values stay in [-127, 127]; -128 is the tile's limit): A at
// -128 reads 0 in the u8 form and 127 reads 255; in the s16 form -128 * -128 pairs make
// vpmaddwd's largest pair sum, 2 * 128 * 128 = 32768.
TEST_CASE("int8: tile_i8 at the extremes of int8", "[int8]") {
    IsaGuard guard;
    std::mt19937 rng(5);
    const int64_t kc = 1021;  // |sum| <= 1021 * 128 * 128 < 2^24
    for (Isa isa : available_isas()) {
        set_isa(isa);
        const IsaKernels& K = detail::active_kernels();
        const int m = K.mr_i8;
        for (int va : {-128, 127})
            for (int vb : {-128, 127}) {
                check_tile(K, std::vector<int>(size_t(m * kc), va),
                           std::vector<int>(size_t(kc * kPanel), vb), m, kPanel, kc);
            }
        // Mixed: each element one of the two ends.
        auto a = random_ints(size_t(m * kc), rng, 0, 1), b = random_ints(size_t(kc * kPanel), rng, 0, 1);
        for (int& x : a) x = x ? 127 : -128;
        for (int& x : b) x = x ? 127 : -128;
        check_tile(K, a, b, m, kPanel, kc);
    }
}

TEST_CASE("int8: quantize_i8 of every ISA equals the generic quantizer bit for bit", "[int8]") {
    IsaGuard guard;
    std::mt19937 rng(11);
    std::vector<std::vector<float>> rows;
    for (int64_t n : {1, 3, 4, 7, 15, 16, 17, 31, 33, 100, 768, 1023})
        rows.push_back(random_vec(size_t(n), rng, -3.0f, 3.0f));
    rows.push_back(std::vector<float>(37, 0.0f));             // all zero
    rows.push_back({-0.0f, 0.0f, -0.0f, 0.0f, -0.0f});        // signed zeros
    rows.push_back({-5.0f, 1e-30f, 5.0f, -2.5f, 2.5f, 0.5f});  // the ends and clamps
    // Exact .5 ties of x * inv: amax = 127 makes inv = 1, so x = i + 0.5 rounds to even.
    std::vector<float> ties{127.0f};
    for (int i = -126; i < 126; ++i) ties.push_back(float(i) + 0.5f);
    rows.push_back(ties);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        const IsaKernels& K = detail::active_kernels();
        for (const auto& x : rows)
            for (I8Rows form : {I8Rows::s8, I8Rows::u8, I8Rows::s16})
                for (int64_t extra : {0, 1, 3, 21}) {
                    const int64_t n = int64_t(x.size()), n_pad = n + extra;
                    INFO("isa " << isa_name(isa) << " n " << n << " n_pad " << n_pad << " form "
                                << int(form));
                    const size_t bytes = size_t(n_pad * detail::i8_rows_bytes(form));
                    std::vector<uint8_t> want(bytes + 8, 0xAB), got(bytes + 8, 0xAB);
                    const float sw = detail::generic_quantize_i8(x.data(), n, n_pad, want.data(), form);
                    const float sg = K.quantize_i8(x.data(), n, n_pad, got.data(), form);
                    CHECK(std::memcmp(&sw, &sg, 4) == 0);
                    REQUIRE(got == want);  // the bytes past n_pad (0xAB) too
                }
        // The ties really are ties, rounded to even.
        std::vector<int8_t> q(ties.size());
        K.quantize_i8(ties.data(), int64_t(ties.size()), int64_t(ties.size()), q.data(), I8Rows::s8);
        CHECK(int(q[1]) == -126);  // -125.5
        CHECK(int(q[2]) == -124);  // -124.5
        CHECK(int(q[127]) == 0);   // 0.5
        CHECK(int(q[128]) == 2);   // 1.5
    }
}

namespace {

// The symmetric quantization of one row as kernels/microkernels.hpp specifies it.
float quantize_ref(const float* x, int64_t n, std::vector<int>& q) {
    float amax = 0.0f;
    for (int64_t i = 0; i < n; ++i) amax = std::max(amax, std::fabs(x[i]));
    const float inv = amax > 0.0f ? 127.0f / amax : 0.0f;
    q.resize(size_t(n));
    for (int64_t i = 0; i < n; ++i)
        q[size_t(i)] = int(std::clamp(std::nearbyint(x[i] * inv), -127.0f, 127.0f));
    return amax / 127.0f;
}

}  // namespace

TEST_CASE("int8: linear with int8 weights matches the double product of its quantized values", "[int8]") {
    IsaGuard guard;
    std::mt19937 rng(13);
    double max_err = 0;
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (int64_t m : {1, 17, 33})
            for (int64_t n : {1, 33, 70})
                for (int64_t k : {1, 5, 259})
                    for (Epilogue ep :
                         {Epilogue::none, Epilogue::relu, Epilogue::gelu, Epilogue::leaky_relu})
                        for (int res : {0, 1, 2}) {  // none, separate, in place
                            INFO("isa " << isa_name(isa) << " m " << m << " n " << n << " k " << k
                                        << " ep " << int(ep) << " residual " << res);
                            const int64_t ldx = k + 3, ldy = n + 5;
                            const auto x = random_vec(size_t(m * ldx), rng);
                            const auto w = random_vec(size_t(n * k), rng);
                            const auto bias = random_vec(size_t(n), rng);
                            const auto r = random_vec(size_t(m * ldy), rng);
                            const auto pw = PackedWeights::pack(w.data(), n, k, Precision::int8);
                            std::vector<float> y = res == 2 ? r : std::vector<float>(size_t(m * ldy), 9.0f);
                            const float* resid = res == 1 ? r.data() : res == 2 ? y.data() : nullptr;
                            // In place with an activation, the residual is read before the
                            // store overwrites it: the same values as r.
                            linear(x.data(), m, ldx, pw, bias.data(), y.data(), ldy, ep, resid, ldy);
                            std::vector<std::vector<int>> qw(static_cast<size_t>(n));
                            std::vector<float> sw(static_cast<size_t>(n));
                            for (int64_t j = 0; j < n; ++j) {
                                sw[size_t(j)] = quantize_ref(w.data() + j * k, k, qw[size_t(j)]);
                                REQUIRE(pw.scales()[j] == sw[size_t(j)]);
                            }
                            double num = 0, den = 0;
                            std::vector<int> qx;
                            for (int64_t i = 0; i < m; ++i) {
                                const float sx = quantize_ref(x.data() + i * ldx, k, qx);
                                for (int64_t j = 0; j < n; ++j) {
                                    int64_t dot = 0;
                                    for (int64_t p = 0; p < k; ++p)
                                        dot += int64_t(qx[size_t(p)]) * qw[size_t(j)][size_t(p)];
                                    const double ab = double(dot) * sx * sw[size_t(j)];
                                    double v = act_ref(ep, ab + bias[size_t(j)]);
                                    const double rv = res ? r[size_t(i * ldy + j)] : 0.0;
                                    v += rv;
                                    // Errors relative to the magnitude of what was summed.
                                    const double mag = std::fabs(ab) + std::fabs(bias[size_t(j)]) + std::fabs(rv);
                                    const double d = y[size_t(i * ldy + j)] - v;
                                    num += d * d;
                                    den += mag * mag;
                                }
                                // Columns past n are untouched.
                                for (int64_t j = n; j < ldy; ++j)
                                    REQUIRE(y[size_t(i * ldy + j)] == (res == 2 ? r[size_t(i * ldy + j)] : 9.0f));
                            }
                            // The int32 sums are exact: what remains is float rounding of
                            // the scaling and epilogue. Measured at most 9.8e-8 (AVX-512,
                            // Zen 5): a 10x margin.
                            max_err = std::max(max_err, std::sqrt(num / den));
                            CHECK(std::sqrt(num / den) < 1e-6);
                        }
    }
    WARN("largest relative error " << max_err);
}

TEST_CASE("int8: weights with a k above the int32-safe limit are refused", "[int8]") {
    // |sum| <= k * 255 * 127 must fit an int32: k <= 66311.
    const int64_t k = (int64_t(1) << 31) / (255 * 127) + 1;
    const std::vector<float> w(size_t(k), 0.5f);
    CHECK_THROWS_AS(PackedWeights::pack(w.data(), 1, k, Precision::int8), nemo::Error);
    CHECK_NOTHROW(PackedWeights::pack(w.data(), 1, k - 1, Precision::int8));
}
