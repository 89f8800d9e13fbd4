#include "nets/field.hpp"

#include <cmath>

#include "core/error.hpp"
#include "kernels/activations.hpp"

namespace nemo::nets {

using kernels::Epilogue;

// ---------------------------------------------------------------------------------------
// PositionalEncoding

void PositionalEncoding::forward(const float* q, int64_t n, float* out) const {
    const int half = length / 6, per = length / 3;
#pragma omp parallel for
    for (int64_t i = 0; i < n; ++i)
        for (int c = 0; c < 3; ++c) {
            float* o = out + i * length + c * per;
            for (int k = 0; k < half; ++k) {
                const float a = q[i * 3 + c] * float(1 << k);  // exact: power of two
                o[k] = std::sin(a);
                o[half + k] = std::cos(a);
            }
        }
}

// In the forward pass this was: s_k = sin(c 2^k), t_k = cos(c 2^k).
// So now: dc = sum_k 2^k (cos(c 2^k) ds_k - sin(c 2^k) dt_k).
void PositionalEncoding::backward(const float* q, int64_t n, const float* dout,
                                  float* dq) const {
    const int half = length / 6, per = length / 3;
#pragma omp parallel for
    for (int64_t i = 0; i < n; ++i)
        for (int c = 0; c < 3; ++c) {
            const float* g = dout + i * length + c * per;
            float acc = 0;
            for (int k = 0; k < half; ++k) {
                const float f = float(1 << k), a = q[i * 3 + c] * f;
                acc += f * (std::cos(a) * g[k] - std::sin(a) * g[half + k]);
            }
            dq[i * 3 + c] = acc;
        }
}

// ---------------------------------------------------------------------------------------
// SkipMlp

namespace {
// The skip connection of hidden layer j (fixed by the reference: res_connection = 2).
bool adds_residual(size_t j) { return j != 0 && j % 2 == 0; }
}  // namespace

SkipMlp SkipMlp::load(weights::Loader& loader, const std::string& prefix, bool vjp) {
    SkipMlp m;
    m.input_layer = Linear::load(loader, prefix + ".input_layer", -1, -1, vjp);
    const int64_t w = m.input_layer.out;
    const int count = loader.count_indexed(prefix + ".hidden_layers.");
    for (int j = 0; j < count; ++j) {
        const std::string p = prefix + ".hidden_layers." + std::to_string(j);
        m.hidden.push_back(Linear::load(loader, p + ".0", w, w, vjp));
        m.hidden_norms.push_back(LayerNorm::load(loader, p + ".1", 1e-5f, w));
    }
    m.output_layer = Linear::load(loader, prefix + ".output_layer", -1, w, vjp);
    return m;
}

Tensor SkipMlp::forward(const Tensor& x) const { return run(x, nullptr); }
Tensor SkipMlp::forward(const Tensor& x, Saved& saved) const { return run(x, &saved); }

// With `s`, keeps the input layer's pre-activation and each hidden layer's LN input and
// statistics; without, the input layer's GELU is fused into its GEMM.
Tensor SkipMlp::run(const Tensor& x, Saved* s) const {
    const int64_t n = rows_of(x, in_dim(), "skip MLP input"), w = input_layer.out;
    Tensor r = Tensor::empty({n, w}), h = Tensor::empty({n, w}), u = Tensor::empty({n, w});
    if (s) {
        *s = Saved{};
        s->input_pre = Tensor::empty({n, w});
        input_layer.forward(x.data(), n, in_dim(), s->input_pre.data(), w);
        kernels::gelu(s->input_pre.data(), r.data(), n * w);
    } else {
        input_layer.forward(x.data(), n, in_dim(), r.data(), w, Epilogue::gelu);
    }
    const float* cur = r.data();
    for (size_t j = 0; j < hidden.size(); ++j) {
        Tensor z = s ? Tensor::empty({n, w}) : u;
        Tensor mean = s ? Tensor::empty({n}) : Tensor(), rstd = s ? Tensor::empty({n}) : Tensor();
        hidden[j].forward(cur, n, w, z.data(), w);
        hidden_norms[j].forward(z.data(), w, n, u.data(), w, s ? mean.data() : nullptr,
                                s ? rstd.data() : nullptr);
        kernels::gelu(u.data(), h.data(), n * w);
        if (adds_residual(j))
            for (int64_t i = 0; i < n * w; ++i) h.data()[i] += r.data()[i];
        cur = h.data();
        if (s) {
            s->pre.push_back(z);
            s->mean.push_back(mean);
            s->rstd.push_back(rstd);
        }
    }
    Tensor y = Tensor::empty({n, out_dim()});
    output_layer.forward(cur, n, w, y.data(), out_dim());
    return y;
}

// In the forward pass this was: x_j = gelu(u_j) (+ r), u_j = LN(z_j), z_j = W_j x_{j-1} + b_j,
// x_{-1} = r = gelu(a), a = W_in in + b_in; out = W_out x_last + b_out.
// So now: dx = dout W_out; per j backwards: dr += dx_j (skip), du = gelu'(u_j) dx_j,
// dz = LN_vjp(du), dx_{j-1} = dz W_j; finally d(in) = (gelu'(a) (dx_{-1} + dr)) W_in.
Tensor SkipMlp::backward(const Saved& s, const Tensor& dy) const {
    const int64_t w = input_layer.out, n = rows_of(dy, out_dim(), "skip MLP output gradient");
    NEMO_CHECK(s.pre.size() == hidden.size() && s.input_pre.defined() &&
                   s.input_pre.size(0) == n,
               "skip MLP backward: saved activations do not match this call");
    Tensor dx = Tensor::empty({n, w}), dr({n, w}), du = Tensor::empty({n, w}),
           u = Tensor::empty({n, w});
    output_layer.backward(dy.data(), n, out_dim(), dx.data(), w);
    for (size_t j = hidden.size(); j-- > 0;) {
        if (adds_residual(j))
            for (int64_t i = 0; i < n * w; ++i) dr.data()[i] += dx.data()[i];
        // u_j is recomputed from the saved LN input instead of being stored.
        hidden_norms[j].forward(s.pre[j].data(), w, n, u.data(), w);
        kernels::gelu_backward(u.data(), dx.data(), du.data(), n * w);
        hidden_norms[j].backward(s.pre[j].data(), w, n, s.mean[j].data(), s.rstd[j].data(),
                                 du.data(), w, du.data(), w);
        hidden[j].backward(du.data(), n, w, dx.data(), w);
    }
    for (int64_t i = 0; i < n * w; ++i) dx.data()[i] += dr.data()[i];
    kernels::gelu_backward(s.input_pre.data(), dx.data(), dx.data(), n * w);
    Tensor din = Tensor::empty({n, in_dim()});
    input_layer.backward(dx.data(), n, w, din.data(), in_dim());
    return din;
}

// ---------------------------------------------------------------------------------------
// Field

Field Field::load(weights::Loader& loader, const std::string& prefix, int pos_enc_length,
                  bool vjp) {
    NEMO_CHECK(pos_enc_length >= 0 && pos_enc_length % 6 == 0, prefix,
               ": positional encoding length ", pos_enc_length, " is not a multiple of 6");
    NEMO_CHECK(pos_enc_length / 6 <= 24, prefix, ": positional encoding length ",
               pos_enc_length, " is too long (frequencies up to 2^", pos_enc_length / 6 - 1, ")");
    Field f;
    f.posenc.length = pos_enc_length;
    f.mlp = SkipMlp::load(loader, prefix + ".skip_mlp", vjp);
    if (pos_enc_length)
        NEMO_CHECK(f.mlp.in_dim() == pos_enc_length, prefix,
                   ".skip_mlp.input_layer.weight takes ", f.mlp.in_dim(),
                   " inputs but the positional encoding gives ", pos_enc_length);
    return f;
}

namespace {
Tensor encode(const PositionalEncoding& pe, const Tensor& q) {
    const int64_t n = rows_of(q, 3, "field input points");
    Tensor e = Tensor::empty({n, int64_t(pe.length)});
    pe.forward(q.data(), n, e.data());
    return e;
}
}  // namespace

Tensor Field::forward(const Tensor& q) const {
    return mlp.forward(posenc.length ? encode(posenc, q) : q);
}

Tensor Field::forward(const Tensor& q, Saved& s) const {
    s.q = q;
    return mlp.forward(posenc.length ? encode(posenc, q) : q, s.mlp);
}

Tensor Field::backward(const Saved& s, const Tensor& dy) const {
    Tensor de = mlp.backward(s.mlp, dy);
    if (!posenc.length) return de;
    const int64_t n = s.q.size(0);
    Tensor dq = Tensor::empty({n, 3});
    posenc.backward(s.q.data(), n, de.data(), dq.data());
    return dq;
}

}  // namespace nemo::nets
