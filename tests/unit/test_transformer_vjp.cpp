// The four transformer layer kinds (nets/transformer) against a naive double-precision
// forward written here from reference-model.md section 5, and their VJPs against central
// differences of that double forward. Tiny odd sizes: d = 24 (head_dim 3), FFN 40.
#include <catch2/catch.hpp>

#include <cmath>
#include <map>
#include <random>
#include <vector>

#include "nets/transformer.hpp"

using namespace nemo;
using namespace nemo::nets;

namespace {

constexpr int64_t D = 24, FF = 40;

struct Rng {
    std::mt19937 gen{1234};
    float uni(float a) { return std::uniform_real_distribution<float>(-a, a)(gen); }
    Tensor tensor(std::vector<int64_t> shape, float a, float offset = 0) {
        Tensor t(shape);
        for (float& v : t.values()) v = offset + uni(a);
        return t;
    }
};

// Linear keeps only packed weights: the double reference finds W by the bias storage.
std::map<const float*, Tensor> weights_by_bias;
Linear linear_from(const Tensor& w, const Tensor& b) {
    weights_by_bias[b.data()] = w;
    return Linear::from(w, b, true);
}
const float* weight_of(const Linear& l) { return weights_by_bias.at(l.bias.data()).data(); }

Linear make_linear(Rng& r, int64_t out, int64_t in) {
    const float a = 1.0f / std::sqrt(float(in));
    return linear_from(r.tensor({out, in}, a), r.tensor({out}, a));
}
LayerNorm make_norm(Rng& r, int64_t d) {
    LayerNorm n;
    n.gamma = r.tensor({d}, 0.3f, 1.0f);
    n.beta = r.tensor({d}, 0.3f);
    n.dim = d;
    return n;
}
MultiheadAttention make_mha(Rng& r, int64_t d) {
    MultiheadAttention a;
    a.d = d;
    const float s = 1.5f / std::sqrt(float(d));  // scores of order 1: softmax not saturated
    Tensor w = r.tensor({3 * d, d}, s), b = r.tensor({3 * d}, s);
    a.q_proj = linear_from(w.slice(0, d), b.slice(0, d));
    a.kv_proj = linear_from(w.slice(d, 3 * d), b.slice(d, 3 * d));
    a.out_proj = make_linear(r, d, d);
    return a;
}

// ---- naive double forward ---------------------------------------------------------------
struct M {
    int64_t r = 0, c = 0;
    std::vector<double> v;
    double& at(int64_t i, int64_t j) { return v[size_t(i * c + j)]; }
    double at(int64_t i, int64_t j) const { return v[size_t(i * c + j)]; }
};
M zeros(int64_t r, int64_t c) { return M{r, c, std::vector<double>(size_t(r * c), 0.0)}; }
M from(const Tensor& t) {
    M m = zeros(t.size(0), t.size(1));
    for (int64_t i = 0; i < t.numel(); ++i) m.v[size_t(i)] = t.data()[i];
    return m;
}
M add(M a, const M& b) {
    for (size_t i = 0; i < a.v.size(); ++i) a.v[i] += b.v[i];
    return a;
}
M lin(const M& x, const Linear& l) {
    M y = zeros(x.r, l.out);
    for (int64_t i = 0; i < x.r; ++i)
        for (int64_t o = 0; o < l.out; ++o) {
            double s = l.bias.data()[o];
            for (int64_t k = 0; k < l.in; ++k) s += x.at(i, k) * weight_of(l)[o * l.in + k];
            y.at(i, o) = s;
        }
    return y;
}
M ln(const M& x, const LayerNorm& n) {
    M y = zeros(x.r, x.c);
    for (int64_t i = 0; i < x.r; ++i) {
        double mu = 0, var = 0;
        for (int64_t j = 0; j < x.c; ++j) mu += x.at(i, j);
        mu /= double(x.c);
        for (int64_t j = 0; j < x.c; ++j) var += (x.at(i, j) - mu) * (x.at(i, j) - mu);
        var /= double(x.c);
        for (int64_t j = 0; j < x.c; ++j)
            y.at(i, j) = (x.at(i, j) - mu) / std::sqrt(var + 1e-5) * n.gamma.data()[j] +
                         n.beta.data()[j];
    }
    return y;
}
M ff(const M& x, const Linear& l1, const Linear& l2) {
    M h = lin(x, l1);
    for (double& v : h.v) v = 0.5 * v * (1.0 + std::erf(v / std::sqrt(2.0)));
    return lin(h, l2);
}
M mha(const MultiheadAttention& a, const M& xq, const M& xkv) {
    const M q = lin(xq, a.q_proj), kv = lin(xkv, a.kv_proj);
    const int64_t hd = a.d / a.heads;
    M o = zeros(xq.r, a.d);
    for (int h = 0; h < a.heads; ++h)
        for (int64_t i = 0; i < xq.r; ++i) {
            std::vector<double> s(size_t(xkv.r));
            double mx = -1e300, sum = 0;
            for (int64_t j = 0; j < xkv.r; ++j) {
                double dot = 0;
                for (int64_t k = 0; k < hd; ++k) dot += q.at(i, h * hd + k) * kv.at(j, h * hd + k);
                s[size_t(j)] = dot / std::sqrt(double(hd));
                mx = std::max(mx, s[size_t(j)]);
            }
            for (double& v : s) sum += (v = std::exp(v - mx));
            for (int64_t j = 0; j < xkv.r; ++j)
                for (int64_t k = 0; k < hd; ++k)
                    o.at(i, h * hd + k) += s[size_t(j)] / sum * kv.at(j, a.d + h * hd + k);
        }
    return lin(o, a.out_proj);
}

M ref_self(const SelfLayer& l, const M& x) {
    if (l.norm_first) {
        const M h = add(x, [&] { M u = ln(x, l.norm1); return mha(l.self_attn, u, u); }());
        return add(h, ff(ln(h, l.norm2), l.linear1, l.linear2));
    }
    const M h = ln(add(x, mha(l.self_attn, x, x)), l.norm1);
    return ln(add(h, ff(h, l.linear1, l.linear2)), l.norm2);
}
M ref_cross(const CrossLayer& l, const M& x, const M& m) {
    if (l.norm_first) {
        const M h = add(x, mha(l.multihead_attn, ln(x, l.norm2), m));
        return add(h, ff(ln(h, l.norm3), l.linear1, l.linear2));
    }
    const M h = ln(add(x, mha(l.multihead_attn, x, m)), l.norm2);
    return ln(add(h, ff(h, l.linear1, l.linear2)), l.norm3);
}
M ref_decoder(const DecoderLayer& l, const M& x, const M& m) {
    if (l.norm_first) {
        const M u = ln(x, l.norm1);
        const M h1 = add(x, mha(l.self_attn, u, u));
        const M h2 = add(h1, mha(l.multihead_attn, ln(h1, l.norm2), m));
        return add(h2, ff(ln(h2, l.norm3), l.linear1, l.linear2));
    }
    const M h1 = ln(add(x, mha(l.self_attn, x, x)), l.norm1);
    const M h2 = ln(add(h1, mha(l.multihead_attn, h1, m)), l.norm2);
    return ln(add(h2, ff(h2, l.linear1, l.linear2)), l.norm3);
}

SelfLayer make_self(Rng& r, bool nf) {
    SelfLayer l;
    l.self_attn = make_mha(r, D);
    l.linear1 = make_linear(r, FF, D);
    l.linear2 = make_linear(r, D, FF);
    l.norm1 = make_norm(r, D);
    l.norm2 = make_norm(r, D);
    l.norm_first = nf;
    return l;
}
CrossLayer make_cross(Rng& r, bool nf) {
    CrossLayer l;
    l.multihead_attn = make_mha(r, D);
    l.linear1 = make_linear(r, FF, D);
    l.linear2 = make_linear(r, D, FF);
    l.norm2 = make_norm(r, D);
    l.norm3 = make_norm(r, D);
    l.norm_first = nf;
    return l;
}
DecoderLayer make_decoder(Rng& r, bool nf) {
    DecoderLayer l;
    l.self_attn = make_mha(r, D);
    l.multihead_attn = make_mha(r, D);
    l.linear1 = make_linear(r, FF, D);
    l.linear2 = make_linear(r, D, FF);
    l.norm1 = make_norm(r, D);
    l.norm2 = make_norm(r, D);
    l.norm3 = make_norm(r, D);
    l.norm_first = nf;
    return l;
}

double rel_l2(const Tensor& got, const M& want) {
    double num = 0, den = 0;
    for (size_t i = 0; i < want.v.size(); ++i) {
        const double e = double(got.data()[i]) - want.v[i];
        num += e * e;
        den += want.v[i] * want.v[i];
    }
    return std::sqrt(num / den);
}

// d/dx sum(c * f(x)) by central differences of the double forward.
template <class F>
M numeric_vjp(const F& f, const M& x, const M& c) {
    M g = zeros(x.r, x.c);
    const double h = 1e-5;
    for (size_t i = 0; i < x.v.size(); ++i) {
        M xp = x, xm = x;
        xp.v[i] += h;
        xm.v[i] -= h;
        const M fp = f(xp), fm = f(xm);
        double s = 0;
        for (size_t k = 0; k < c.v.size(); ++k) s += c.v[k] * (fp.v[k] - fm.v[k]);
        g.v[i] = s / (2 * h);
    }
    return g;
}

template <class F, class FB>
void check_layer(const char* what, const F& ref, const Tensor& x, const Tensor& out,
                 const Tensor& out_saved, const FB& backward, Rng& r) {
    INFO(what);
    const M xd = from(x);
    const double fwd = rel_l2(out, ref(xd));
    CHECK(fwd <= 1e-5);
    CHECK(rel_l2(out_saved, ref(xd)) <= 1e-5);
    const Tensor c = r.tensor({x.size(0), D}, 1.0f);
    const Tensor dx = backward(c);
    const double bwd = rel_l2(dx, numeric_vjp(ref, xd, from(c)));
    INFO("forward rel L2 " << fwd << ", VJP rel L2 " << bwd);
    CHECK(bwd <= 1e-4);
}

}  // namespace

TEST_CASE("transformer: self layer forward and VJP, post- and pre-norm", "[nets][vjp]") {
    for (bool nf : {false, true}) {
        Rng r;
        const SelfLayer l = make_self(r, nf);
        const Tensor x = r.tensor({7, D}, 1.0f);
        SelfLayer::Saved s;
        const Tensor y = l.forward(x, s);
        check_layer(nf ? "self pre-norm" : "self post-norm",
                    [&](const M& xd) { return ref_self(l, xd); }, x, l.forward(x), y,
                    [&](const Tensor& c) { return l.backward(s, c); }, r);
    }
}

TEST_CASE("transformer: cross layer forward and VJP, post- and pre-norm", "[nets][vjp]") {
    for (bool nf : {false, true}) {
        Rng r;
        const CrossLayer l = make_cross(r, nf);
        const Tensor x = r.tensor({5, D}, 1.0f), m = r.tensor({9, D}, 1.0f);
        const MultiheadAttention::Memory mem = l.project_memory(m);
        CrossLayer::Saved s;
        const Tensor y = l.forward(x, mem, s);
        check_layer(nf ? "cross pre-norm" : "cross post-norm",
                    [&](const M& xd) { return ref_cross(l, xd, from(m)); }, x,
                    l.forward(x, mem), y,
                    [&](const Tensor& c) { return l.backward(s, mem, c); }, r);
    }
}

TEST_CASE("transformer: decoder layer forward and VJP, post- and pre-norm", "[nets][vjp]") {
    for (bool nf : {false, true}) {
        Rng r;
        const DecoderLayer l = make_decoder(r, nf);
        const Tensor x = r.tensor({6, D}, 1.0f), m = r.tensor({11, D}, 1.0f);
        const MultiheadAttention::Memory mem = l.project_memory(m);
        DecoderLayer::Saved s;
        const Tensor y = l.forward(x, mem, s);
        check_layer(nf ? "decoder pre-norm" : "decoder post-norm",
                    [&](const M& xd) { return ref_decoder(l, xd, from(m)); }, x,
                    l.forward(x, mem), y,
                    [&](const Tensor& c) { return l.backward(s, mem, c); }, r);
    }
}

TEST_CASE("transformer: batched blocks equal separate calls", "[nets]") {
    for (bool nf : {false, true}) {
        Rng r;
        const SelfLayer sl = make_self(r, nf);
        const CrossLayer cl = make_cross(r, nf);
        const DecoderLayer dl = make_decoder(r, nf);
        const int64_t n = 5;
        const Tensor x = r.tensor({3 * n, D}, 1.0f);
        const Tensor mems[] = {r.tensor({4, D}, 1.0f), r.tensor({9, D}, 1.0f),
                               r.tensor({6, D}, 1.0f)};
        std::vector<MultiheadAttention::Memory> cm, dm;
        for (const Tensor& m : mems) {
            cm.push_back(cl.project_memory(m));
            dm.push_back(dl.project_memory(m));
        }
        const MultiheadAttention::Memory* cp[] = {&cm[0], &cm[1], &cm[2]};
        const MultiheadAttention::Memory* dp[] = {&dm[0], &dm[1], &dm[2]};
        const Tensor ys = sl.forward(x, 3), yc = cl.forward(x, cp), yd = dl.forward(x, dp);
        for (int64_t b = 0; b < 3; ++b) {
            const Tensor xb = x.slice(b * n, (b + 1) * n).clone();
            const M want_s = ref_self(sl, from(xb));
            const M want_c = ref_cross(cl, from(xb), from(mems[b]));
            const M want_d = ref_decoder(dl, from(xb), from(mems[b]));
            CHECK(rel_l2(ys.slice(b * n, (b + 1) * n), want_s) <= 1e-5);
            CHECK(rel_l2(yc.slice(b * n, (b + 1) * n), want_c) <= 1e-5);
            CHECK(rel_l2(yd.slice(b * n, (b + 1) * n), want_d) <= 1e-5);
        }
        // One memory shared by every block.
        const MultiheadAttention::Memory* shared[] = {&cm[1]};
        const Tensor y1 = cl.forward(x, shared);
        CHECK(rel_l2(y1, ref_cross(cl, from(x), from(mems[1]))) <= 1e-5);
    }
}

TEST_CASE("transformer: mismatched tokens and memories are errors", "[nets]") {
    Rng r;
    const CrossLayer cl = make_cross(r, false);
    const SelfLayer sl = make_self(r, false);
    const MultiheadAttention::Memory m = cl.project_memory(r.tensor({4, D}, 1.0f));
    const MultiheadAttention::Memory* two[] = {&m, &m};
    CHECK_THROWS_WITH(cl.forward(r.tensor({5, D}, 1.0f), two),
                      Catch::Contains("do not split into 2 blocks"));
    CHECK_THROWS_WITH(sl.forward(r.tensor({5, D + 1}, 1.0f)), Catch::Contains("tokens must be"));
}
