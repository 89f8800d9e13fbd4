// attention() and attention_backward() against naive double-precision versions, and the
// backward against finite differences of the forward, on every ISA this CPU has.
#include <catch2/catch.hpp>

#include <cmath>
#include <random>
#include <vector>

#include "core/bf16.hpp"
#include "kernels/attention.hpp"
#include "kernels/dispatch.hpp"

using namespace nemo::kernels;

namespace {

std::vector<float> random_vec(size_t n, std::mt19937& rng, float amp) {
    std::uniform_real_distribution<float> dist(-amp, amp);
    std::vector<float> v(n);
    for (float& x : v) x = dist(rng);
    return v;
}

struct Problem {
    int64_t nq, nk;
    int heads, d;
    int64_t ldq, ldk, ldv, ldo;
    float scale;
    std::vector<float> q, k, v;
    // The operands as the kernels take them.
    ConstMatView Q() const { return {q.data(), ldq}; }
    ConstMatView K() const { return {k.data(), ldk}; }
    ConstMatView V() const { return {v.data(), ldv}; }
};

Problem make(int64_t nq, int64_t nk, int heads, int d, float amp, std::mt19937& rng) {
    Problem p{nq, nk, heads, d, 0, 0, 0, 0, 1.0f / std::sqrt(float(d)), {}, {}, {}};
    const int64_t w = int64_t(heads) * d;
    p.ldq = w + 3;  // row strides wider than the heads, as column blocks of a packed QKV
    p.ldk = w + 1;
    p.ldv = w + 5;
    p.ldo = w + 2;
    p.q = random_vec(size_t(nq * p.ldq), rng, amp);
    p.k = random_vec(size_t(nk * p.ldk), rng, amp);
    p.v = random_vec(size_t(nk * p.ldv), rng, 1.0f);
    return p;
}

// Softmax probabilities of one head in double: P[nq, nk], and lse[nq].
void probs_ref(const Problem& p, int h, std::vector<double>& P, std::vector<double>& lse) {
    P.assign(size_t(p.nq * p.nk), 0.0);
    lse.assign(size_t(p.nq), 0.0);
    for (int64_t i = 0; i < p.nq; ++i) {
        double mx = -INFINITY;
        for (int64_t j = 0; j < p.nk; ++j) {
            double s = 0;
            for (int c = 0; c < p.d; ++c)
                s += double(p.q[i * p.ldq + h * p.d + c]) * p.k[j * p.ldk + h * p.d + c];
            s *= p.scale;
            P[size_t(i * p.nk + j)] = s;
            mx = std::max(mx, s);
        }
        double sum = 0;
        for (int64_t j = 0; j < p.nk; ++j) sum += std::exp(P[size_t(i * p.nk + j)] - mx);
        for (int64_t j = 0; j < p.nk; ++j)
            P[size_t(i * p.nk + j)] = std::exp(P[size_t(i * p.nk + j)] - mx) / sum;
        lse[size_t(i)] = mx + std::log(sum);
    }
}

// Output rows are convex combinations of V rows (|v| <= 1), so the float error is about
// u * (number of accumulated terms)^(1/2) of 1, plus the softmax exp error (~1e-7).
double out_tol(int64_t nk, int d) { return 1e-6 + 4 * 6e-8 * std::sqrt(double(nk + d)); }

}  // namespace

// Precision::bf16 on a CPU with bf16 dot products rounds Q * scale * log2(e), K, the
// unnormalised probabilities (in [0, 1]) and V to bf16. The reference takes the same
// rounded Q, K and V in double; rounding each probability moves it by at most 2^-9 of
// itself, so an output (a convex combination of |v| <= 1) moves by at most 2^-9 more.
// Elsewhere bf16 attention is the f32 one.
TEST_CASE("attention forward with Precision::bf16 matches a double reference of the rounded operands",
          "[attention][bf16]") {
    std::mt19937 rng(29);
    struct Case { int64_t nq, nk; int heads, d; };
    const Case cases[] = {{1, 1, 1, 64}, {17, 300, 2, 64}, {65, 141, 2, 96}, {70, 131, 2, 5},
                          {3, 257, 1, 17}, {130, 77, 1, 64}};
    auto bf = [](double x) { return double(nemo::bf16_to_f32(nemo::f32_to_bf16(float(x)))); };
    for (Isa isa : available_isas()) {
        set_isa(isa);
        const bool rounded = bf16_dot_available();
        for (const Case& cs : cases) {
            INFO("isa " << isa_name(isa) << " nq " << cs.nq << " nk " << cs.nk << " heads "
                        << cs.heads << " d " << cs.d);
            Problem p = make(cs.nq, cs.nk, cs.heads, cs.d, 1.0f, rng);
            std::vector<float> o(size_t(p.nq * p.ldo), 77.0f), lse(size_t(p.heads * p.nq));
            attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o.data(), p.ldo},
                      lse.data(), Precision::bf16);
            const double log2e = 1.44269504088896341;
            const float qscale = p.scale * float(log2e);
            double worst = 0, worst_lse = 0;
            for (int h = 0; h < p.heads; ++h)
                for (int64_t i = 0; i < p.nq; ++i) {
                    std::vector<double> s2(size_t(p.nk));  // base-2 scores
                    double mx = -INFINITY;
                    for (int64_t j = 0; j < p.nk; ++j) {
                        double t = 0;
                        for (int c = 0; c < p.d; ++c) {
                            const float qv = p.q[i * p.ldq + h * p.d + c], kv = p.k[j * p.ldk + h * p.d + c];
                            t += rounded ? bf(qv * qscale) * bf(kv) : double(qv) * qscale * kv;
                        }
                        s2[size_t(j)] = t;
                        mx = std::max(mx, t);
                    }
                    double sum = 0;
                    for (double t : s2) sum += std::exp2(t - mx);
                    for (int c = 0; c < p.d; ++c) {
                        double r = 0;
                        for (int64_t j = 0; j < p.nk; ++j) {
                            const float vv = p.v[j * p.ldv + h * p.d + c];
                            r += std::exp2(s2[size_t(j)] - mx) / sum * (rounded ? bf(vv) : double(vv));
                        }
                        worst = std::max(worst, std::fabs(o[i * p.ldo + h * p.d + c] - r));
                    }
                    const double L = (mx + std::log2(sum)) / log2e;
                    worst_lse = std::max(worst_lse, std::fabs(lse[h * p.nq + i] - L) / std::max(1.0, std::fabs(L)));
                }
            CHECK(worst <= out_tol(p.nk, p.d) + (rounded ? std::ldexp(1.0, -9) : 0.0));
            CHECK(worst_lse <= 2e-6);
            for (int64_t i = 0; i < p.nq; ++i)  // padding columns untouched
                for (int64_t c = int64_t(p.heads) * p.d; c < p.ldo; ++c) REQUIRE(o[i * p.ldo + c] == 77.0f);
        }
    }
}

// K/V packed once (a NeMO's memory) give the bytes of the bf16 forward that rounds them in
// the call (checked against the double reference above); without bf16 dot products there is
// nothing to pack for.
TEST_CASE("attention with K/V packed once equals the per-call bf16 forward", "[attention][bf16]") {
    std::mt19937 rng(31);
    struct Case { int64_t nq, nk; int heads, d; };
    const Case cases[] = {{1, 1, 1, 64}, {17, 300, 2, 64}, {65, 141, 2, 96}, {3, 257, 1, 17},
                          {130, 1030, 3, 5}};
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (const Case& cs : cases) {
            INFO("isa " << isa_name(isa) << " nq " << cs.nq << " nk " << cs.nk << " heads "
                        << cs.heads << " d " << cs.d);
            const Problem p = make(cs.nq, cs.nk, cs.heads, cs.d, 1.0f, rng);
            if (!bf16_dot_available()) {
                REQUIRE_THROWS_WITH(PackedKV::pack(p.K(), p.V(), p.nk, p.heads, p.d),
                                    Catch::Contains("no bf16 dot products"));
                continue;
            }
            const PackedKV kv = PackedKV::pack(p.K(), p.V(), p.nk, p.heads, p.d);
            CHECK(kv.keys() == p.nk);
            std::vector<float> o1(size_t(p.nq * p.ldo), 77.0f), o2 = o1;
            std::vector<float> l1(size_t(p.heads * p.nq)), l2 = l1;
            attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o1.data(), p.ldo},
                      l1.data(), Precision::bf16);
            attention(p.Q(), kv, p.nq, p.scale, {o2.data(), p.ldo}, l2.data());
            CHECK(o1 == o2);
            CHECK(l1 == l2);
        }
    }
}

TEST_CASE("attention forward matches a double reference", "[attention]") {
    std::mt19937 rng(5);
    struct Case { int64_t nq, nk; int heads, d; float amp; };
    const Case cases[] = {
        {1, 1, 1, 64, 1.0f},    {1, 300, 2, 96, 1.0f},  {17, 1, 3, 64, 1.0f},
        {33, 129, 2, 96, 1.0f}, {65, 200, 1, 17, 1.0f}, {70, 131, 2, 5, 1.0f},
        {3, 257, 2, 1, 1.0f},   {100, 77, 1, 130, 1.0f},
        {40, 150, 2, 64, 30.0f},  // scores of several hundred: softmax must stay stable
    };
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (const Case& cs : cases) {
            INFO("isa " << isa_name(isa) << " nq " << cs.nq << " nk " << cs.nk << " heads "
                        << cs.heads << " d " << cs.d << " amp " << cs.amp);
            Problem p = make(cs.nq, cs.nk, cs.heads, cs.d, cs.amp, rng);
            std::vector<float> o(size_t(p.nq * p.ldo), 77.0f), lse(size_t(p.heads * p.nq));
            attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o.data(), p.ldo},
                      lse.data());
            double worst = 0, worst_lse = 0;
            for (int h = 0; h < p.heads; ++h) {
                std::vector<double> P, L;
                probs_ref(p, h, P, L);
                for (int64_t i = 0; i < p.nq; ++i) {
                    for (int c = 0; c < p.d; ++c) {
                        double r = 0;
                        for (int64_t j = 0; j < p.nk; ++j)
                            r += P[size_t(i * p.nk + j)] * p.v[j * p.ldv + h * p.d + c];
                        worst = std::max(worst, std::fabs(o[i * p.ldo + h * p.d + c] - r));
                    }
                    // lse is a sum of |scores|-sized terms: relative to max(1, |lse|).
                    worst_lse = std::max(worst_lse, std::fabs(lse[h * p.nq + i] - L[size_t(i)]) /
                                                        std::max(1.0, std::fabs(L[size_t(i)])));
                }
            }
            // Scores of magnitude S carry float error ~u*S into the exponent.
            const double amp_factor = double(cs.amp) * cs.amp * std::sqrt(double(cs.d)) * p.scale;
            CHECK(worst <= out_tol(p.nk, p.d) * std::max(1.0, amp_factor));
            CHECK(worst_lse <= 2e-6);
            for (int64_t i = 0; i < p.nq; ++i)  // padding columns untouched
                for (int64_t c = int64_t(p.heads) * p.d; c < p.ldo; ++c)
                    REQUIRE(o[i * p.ldo + c] == 77.0f);
        }
    }
}

TEST_CASE("attention forward without lse output", "[attention]") {
    std::mt19937 rng(9);
    Problem p = make(20, 40, 2, 64, 1.0f, rng);
    std::vector<float> o1(size_t(p.nq * p.ldo)), o2(size_t(p.nq * p.ldo)),
        lse(size_t(p.heads * p.nq));
    attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o1.data(), p.ldo},
              lse.data());
    attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o2.data(), p.ldo});
    CHECK(o1 == o2);
}

namespace {

struct Grads {
    std::vector<float> dq, dk, dv;
};

// Runs forward + backward with dO = g and leading dimensions of the gradients wider than
// the heads.
Grads run_backward(const Problem& p, const std::vector<float>& g, int64_t ldg) {
    std::vector<float> o(size_t(p.nq * p.ldo)), lse(size_t(p.heads * p.nq));
    attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o.data(), p.ldo},
              lse.data());
    Grads r;
    r.dq.assign(size_t(p.nq * p.ldq), 55.0f);
    r.dk.assign(size_t(p.nk * p.ldk), 55.0f);
    r.dv.assign(size_t(p.nk * p.ldv), 55.0f);
    attention_backward(p.Q(), p.K(), p.V(), {o.data(), p.ldo}, lse.data(), {g.data(), ldg},
                       p.nq, p.nk, p.heads, p.d, p.scale, {r.dq.data(), p.ldq},
                       {r.dk.data(), p.ldk}, {r.dv.data(), p.ldv});
    return r;
}

}  // namespace

TEST_CASE("attention backward matches a double reference", "[attention]") {
    std::mt19937 rng(13);
    struct Case { int64_t nq, nk; int heads, d; };
    const Case cases[] = {{1, 1, 1, 8}, {1, 70, 2, 96}, {33, 1, 1, 64},
                          {65, 300, 2, 17}, {70, 260, 3, 64}};
    for (Isa isa : available_isas()) {
        set_isa(isa);
        for (const Case& cs : cases) {
            INFO("isa " << isa_name(isa) << " nq " << cs.nq << " nk " << cs.nk << " heads "
                        << cs.heads << " d " << cs.d);
            Problem p = make(cs.nq, cs.nk, cs.heads, cs.d, 1.0f, rng);
            const int64_t ldg = int64_t(p.heads) * p.d + 4;
            const auto g = random_vec(size_t(p.nq * ldg), rng, 1.0f);
            const Grads got = run_backward(p, g, ldg);
            double err_q = 0, err_k = 0, err_v = 0, mag = 0;
            for (int h = 0; h < p.heads; ++h) {
                std::vector<double> P, L;
                probs_ref(p, h, P, L);
                const int64_t nq = p.nq, nk = p.nk;
                const int d = p.d;
                auto Q = [&](int64_t i, int c) { return double(p.q[i * p.ldq + h * d + c]); };
                auto Kk = [&](int64_t j, int c) { return double(p.k[j * p.ldk + h * d + c]); };
                auto V = [&](int64_t j, int c) { return double(p.v[j * p.ldv + h * d + c]); };
                auto G = [&](int64_t i, int c) { return double(g[i * ldg + h * d + c]); };
                // dP = G V^T, dS = P (dP - rowsum(P dP)), dQ = s dS K, dK = s dS^T Q, dV = P^T G
                std::vector<double> dS(size_t(nq * nk));
                for (int64_t i = 0; i < nq; ++i) {
                    double dsum = 0;
                    for (int64_t j = 0; j < nk; ++j) {
                        double dp = 0;
                        for (int c = 0; c < d; ++c) dp += G(i, c) * V(j, c);
                        dS[size_t(i * nk + j)] = dp;
                        dsum += P[size_t(i * nk + j)] * dp;
                    }
                    for (int64_t j = 0; j < nk; ++j)
                        dS[size_t(i * nk + j)] = P[size_t(i * nk + j)] * (dS[size_t(i * nk + j)] - dsum);
                }
                for (int c = 0; c < d; ++c) {
                    for (int64_t i = 0; i < nq; ++i) {
                        double r = 0;
                        for (int64_t j = 0; j < nk; ++j) r += dS[size_t(i * nk + j)] * Kk(j, c);
                        r *= p.scale;
                        err_q = std::max(err_q, std::fabs(got.dq[i * p.ldq + h * d + c] - r));
                        mag = std::max(mag, std::fabs(r));
                    }
                    for (int64_t j = 0; j < nk; ++j) {
                        double rk = 0, rv = 0;
                        for (int64_t i = 0; i < nq; ++i) {
                            rk += dS[size_t(i * nk + j)] * Q(i, c);
                            rv += P[size_t(i * nk + j)] * G(i, c);
                        }
                        rk *= p.scale;
                        err_k = std::max(err_k, std::fabs(got.dk[j * p.ldk + h * d + c] - rk));
                        err_v = std::max(err_v, std::fabs(got.dv[j * p.ldv + h * d + c] - rv));
                        mag = std::max({mag, std::fabs(rk), std::fabs(rv)});
                    }
                }
            }
            // Sums of up to max(nq, nk) * d float products of O(1) terms.
            const double tol = 1e-6 + 8 * 6e-8 * std::sqrt(double(std::max(p.nq, p.nk) * p.d));
            CHECK(err_q <= tol * std::max(1.0, mag));
            CHECK(err_k <= tol * std::max(1.0, mag));
            CHECK(err_v <= tol * std::max(1.0, mag));
            // Columns past the heads are left alone.
            for (int64_t i = 0; i < p.nq; ++i)
                for (int64_t c = int64_t(p.heads) * p.d; c < p.ldq; ++c)
                    REQUIRE(got.dq[i * p.ldq + c] == 55.0f);
        }
    }
}

TEST_CASE("attention backward agrees with finite differences of the forward",
          "[attention]") {
    std::mt19937 rng(17);
    Problem p = make(3, 5, 2, 4, 1.0f, rng);
    const int64_t ldg = int64_t(p.heads) * p.d;
    const auto g = random_vec(size_t(p.nq * ldg), rng, 1.0f);
    // L = sum(g * O), evaluated in float by the kernel itself.
    auto loss = [&](const Problem& pp) {
        std::vector<float> o(size_t(pp.nq * pp.ldo));
        attention(pp.Q(), pp.K(), pp.V(), pp.nq, pp.nk, pp.heads, pp.d, pp.scale,
                  {o.data(), pp.ldo});
        double s = 0;
        for (int64_t i = 0; i < pp.nq; ++i)
            for (int64_t c = 0; c < ldg; ++c) s += double(g[i * ldg + c]) * o[i * pp.ldo + c];
        return s;
    };
    for (Isa isa : available_isas()) {
        set_isa(isa);
        INFO("isa " << isa_name(isa));
        const Grads got = run_backward(p, g, ldg);
        // Central differences with h = 1e-2: truncation error O(h^2) ~ 1e-4, float
        // rounding in L ~ 1e-7 / h = 1e-5.
        const float h = 1e-2f;
        auto check = [&](std::vector<float> Problem::*field, const std::vector<float>& grad,
                         int64_t rows, int64_t ld) {
            for (int64_t i = 0; i < rows; ++i)
                for (int64_t c = 0; c < ldg; ++c) {
                    Problem pp = p, pm = p;
                    (pp.*field)[i * ld + c] += h;
                    (pm.*field)[i * ld + c] -= h;
                    const double fd = (loss(pp) - loss(pm)) / (2.0 * h);
                    INFO("row " << i << " col " << c);
                    CHECK(std::fabs(grad[i * ld + c] - fd) <= 5e-4);
                }
        };
        check(&Problem::q, got.dq, p.nq, p.ldq);
        check(&Problem::k, got.dk, p.nk, p.ldk);
        check(&Problem::v, got.dv, p.nk, p.ldv);
    }
}

TEST_CASE("attention backward with dK and dV omitted", "[attention]") {
    std::mt19937 rng(19);
    Problem p = make(9, 11, 1, 8, 1.0f, rng);
    const int64_t ldg = p.d;
    const auto g = random_vec(size_t(p.nq * ldg), rng, 1.0f);
    const Grads full = run_backward(p, g, ldg);
    std::vector<float> o(size_t(p.nq * p.ldo)), lse(size_t(p.nq));
    attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o.data(), p.ldo},
              lse.data());
    std::vector<float> dq(size_t(p.nq * p.ldq), 55.0f);
    attention_backward(p.Q(), p.K(), p.V(), {o.data(), p.ldo}, lse.data(), {g.data(), ldg},
                       p.nq, p.nk, p.heads, p.d, p.scale, {dq.data(), p.ldq});
    CHECK(dq == full.dq);
}

// The dQ-only path ((head, query block) work items) and the dQ sums of the full path
// ((head, key block) items, per-thread buffers) add in different orders: equal up to
// rounding, over several blocks each way and on every ISA.
TEST_CASE("attention backward dQ only agrees with the full backward over many blocks",
          "[attention]") {
    std::mt19937 rng(23);
    Problem p = make(150, 333, 3, 40, 1.0f, rng);
    const int64_t ldg = int64_t(p.heads) * p.d + 1;
    const auto g = random_vec(size_t(p.nq * ldg), rng, 1.0f);
    for (Isa isa : available_isas()) {
        set_isa(isa);
        INFO("isa " << isa_name(isa));
        const Grads full = run_backward(p, g, ldg);
        std::vector<float> o(size_t(p.nq * p.ldo)), lse(size_t(p.heads * p.nq));
        attention(p.Q(), p.K(), p.V(), p.nq, p.nk, p.heads, p.d, p.scale, {o.data(), p.ldo},
                  lse.data());
        std::vector<float> dq(size_t(p.nq * p.ldq), 55.0f);
        attention_backward(p.Q(), p.K(), p.V(), {o.data(), p.ldo}, lse.data(), {g.data(), ldg},
                           p.nq, p.nk, p.heads, p.d, p.scale, {dq.data(), p.ldq});
        double err = 0, mag = 0;
        for (size_t i = 0; i < dq.size(); ++i) {
            err = std::max(err, double(std::fabs(dq[i] - full.dq[i])));
            mag = std::max(mag, double(std::fabs(full.dq[i])));
        }
        CHECK(mag > 1e-3);
        CHECK(err <= 1e-6 * std::max(1.0, mag));
    }
}

TEST_CASE("attention backward without queries gives zero dK and dV", "[attention]") {
    std::mt19937 rng(29);
    Problem p = make(0, 7, 2, 8, 1.0f, rng);
    const auto got = run_backward(p, {}, int64_t(p.heads) * p.d);
    for (int64_t j = 0; j < p.nk; ++j)
        for (int64_t c = 0; c < int64_t(p.heads) * p.d; ++c) {
            REQUIRE(got.dk[j * p.ldk + c] == 0.0f);
            REQUIRE(got.dv[j * p.ldv + c] == 0.0f);
        }
}
