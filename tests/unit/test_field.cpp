// Positional encoding + skip MLP (nets/field) against a naive double forward written here
// from reference-model.md section 6.4, and their VJPs against central differences of it.
#include <catch2/catch.hpp>

#include <cmath>
#include <map>
#include <random>
#include <vector>

#include "nets/field.hpp"

using namespace nemo;
using namespace nemo::nets;

namespace {

std::mt19937 gen{77};
float uni(float a) { return std::uniform_real_distribution<float>(-a, a)(gen); }
Tensor rand_tensor(std::vector<int64_t> shape, float a, float offset = 0) {
    Tensor t(shape);
    for (float& v : t.values()) v = offset + uni(a);
    return t;
}
// Linear keeps only packed weights: the double reference finds W by the bias storage.
std::map<const float*, Tensor> weights_by_bias;
const float* weight_of(const Linear& l) { return weights_by_bias.at(l.bias.data()).data(); }
Linear make_linear(int64_t out, int64_t in) {
    const float a = 1.5f / std::sqrt(float(in));
    const Tensor w = rand_tensor({out, in}, a), b = rand_tensor({out}, a);
    weights_by_bias[b.data()] = w;
    return Linear::from(w, b, true);
}

// in -> width (hidden layers) -> out
SkipMlp make_mlp(int64_t in, int64_t width, int hidden, int64_t out) {
    SkipMlp m;
    m.input_layer = make_linear(width, in);
    for (int j = 0; j < hidden; ++j) {
        m.hidden.push_back(make_linear(width, width));
        LayerNorm n;
        n.gamma = rand_tensor({width}, 0.3f, 1.0f);
        n.beta = rand_tensor({width}, 0.3f);
        n.dim = width;
        m.hidden_norms.push_back(n);
    }
    m.output_layer = make_linear(out, width);
    return m;
}

using V = std::vector<double>;  // row-major [rows, cols]

V lin(const V& x, int64_t rows, const Linear& l) {
    V y(size_t(rows * l.out));
    for (int64_t i = 0; i < rows; ++i)
        for (int64_t o = 0; o < l.out; ++o) {
            double s = l.bias.data()[o];
            for (int64_t k = 0; k < l.in; ++k)
                s += x[size_t(i * l.in + k)] * weight_of(l)[o * l.in + k];
            y[size_t(i * l.out + o)] = s;
        }
    return y;
}
double gelu(double v) { return 0.5 * v * (1.0 + std::erf(v / std::sqrt(2.0))); }

V ref_field(const Field& f, const V& q, int64_t rows) {
    V in = q;
    if (f.posenc.length) {
        const int per = f.posenc.length / 3, half = per / 2;
        in.assign(size_t(rows * f.posenc.length), 0.0);
        for (int64_t i = 0; i < rows; ++i)
            for (int c = 0; c < 3; ++c)
                for (int k = 0; k < half; ++k) {
                    const double a = q[size_t(i * 3 + c)] * std::pow(2.0, k);
                    in[size_t(i * f.posenc.length + c * per + k)] = std::sin(a);
                    in[size_t(i * f.posenc.length + c * per + half + k)] = std::cos(a);
                }
    }
    V x = lin(in, rows, f.mlp.input_layer);
    for (double& v : x) v = gelu(v);
    const V r = x;
    const int64_t w = f.mlp.input_layer.out;
    for (size_t j = 0; j < f.mlp.hidden.size(); ++j) {
        x = lin(x, rows, f.mlp.hidden[j]);
        const LayerNorm& n = f.mlp.hidden_norms[j];
        for (int64_t i = 0; i < rows; ++i) {
            double mu = 0, var = 0;
            for (int64_t c = 0; c < w; ++c) mu += x[size_t(i * w + c)];
            mu /= double(w);
            for (int64_t c = 0; c < w; ++c) var += std::pow(x[size_t(i * w + c)] - mu, 2);
            var /= double(w);
            for (int64_t c = 0; c < w; ++c) {
                double& v = x[size_t(i * w + c)];
                v = gelu((v - mu) / std::sqrt(var + 1e-5) * n.gamma.data()[c] + n.beta.data()[c]);
                if (j != 0 && j % 2 == 0) v += r[size_t(i * w + c)];
            }
        }
    }
    return lin(x, rows, f.mlp.output_layer);
}

double rel_l2(const Tensor& got, const V& want) {
    double num = 0, den = 0;
    for (size_t i = 0; i < want.size(); ++i) {
        num += std::pow(double(got.data()[i]) - want[i], 2);
        den += want[i] * want[i];
    }
    return std::sqrt(num / den);
}

void check_field(const Field& f, int64_t rows, float input_range) {
    const Tensor q = rand_tensor({rows, f.in_dim()}, input_range);
    const V qd(q.data(), q.data() + q.numel());
    Field::Saved s;
    const Tensor y = f.forward(q, s);
    const V want = ref_field(f, qd, rows);
    CHECK(rel_l2(f.forward(q), want) <= 1e-5);
    CHECK(rel_l2(y, want) <= 1e-5);

    const Tensor c = rand_tensor({rows, f.out_dim()}, 1.0f);
    const Tensor dq = f.backward(s, c);
    REQUIRE(dq.shape() == q.shape());
    V num(qd.size());
    const double h = 1e-6;
    for (size_t i = 0; i < qd.size(); ++i) {
        V qp = qd, qm = qd;
        qp[i] += h;
        qm[i] -= h;
        const V fp = ref_field(f, qp, rows), fm = ref_field(f, qm, rows);
        double acc = 0;
        for (size_t k = 0; k < fp.size(); ++k) acc += c.data()[k] * (fp[k] - fm[k]);
        num[i] = acc / (2 * h);
    }
    const double err = rel_l2(dq, num);
    INFO("VJP rel L2 " << err);
    CHECK(err <= 1e-4);
}

}  // namespace

TEST_CASE("field: point encoder with positional encoding, forward and VJP", "[nets][vjp]") {
    Field f;
    f.posenc.length = 18;  // frequencies 1, 2, 4
    f.mlp = make_mlp(18, 10, 5, 7);  // residual added after hidden layers 2 and 4
    check_field(f, 9, 1.0f);
}

TEST_CASE("field: skip MLP without positional encoding (UDF shape), forward and VJP",
          "[nets][vjp]") {
    Field f;
    f.mlp = make_mlp(13, 11, 4, 1);
    check_field(f, 6, 1.5f);
}

TEST_CASE("field: positional encoding layout is [sin..., cos...] per coordinate x, y, z",
          "[nets]") {
    PositionalEncoding pe{12};
    const float q[3] = {0.3f, -0.7f, 1.1f};
    float out[12];
    pe.forward(q, 1, out);
    for (int c = 0; c < 3; ++c)
        for (int k = 0; k < 2; ++k) {
            CHECK(out[c * 4 + k] == Approx(std::sin(q[c] * std::pow(2.0, k))).margin(1e-6));
            CHECK(out[c * 4 + 2 + k] == Approx(std::cos(q[c] * std::pow(2.0, k))).margin(1e-6));
        }
}
