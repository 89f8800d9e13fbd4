#include "nets/transformer.hpp"

#include <cmath>

#include "core/error.hpp"
#include "kernels/activations.hpp"
#include "kernels/attention.hpp"

namespace nemo::nets {

using kernels::Epilogue;
using Memory = MultiheadAttention::Memory;

// ---------------------------------------------------------------------------------------
// MultiheadAttention

MultiheadAttention MultiheadAttention::load(weights::Loader& loader, const std::string& prefix,
                                            int64_t d, bool vjp) {
    NEMO_CHECK(d > 0 && d % kTransformerHeads == 0, prefix, ": model width ", d,
               " is not a positive multiple of ", kTransformerHeads, " heads");
    MultiheadAttention a;
    a.d = d;
    // in_proj's rows [0, d) project the queries, [d, 3d) keys and values.
    auto rows = [&](int64_t r0, int64_t r1) {
        const Tensor w = loader.take_view(prefix + ".in_proj_weight", {3 * d, d});
        const Tensor b = loader.take(prefix + ".in_proj_bias", {3 * d});
        return Linear::from(w.slice(r0, r1), b.slice(r0, r1), vjp, loader.precision());
    };
    a.q_proj = loader.packed<Linear>(prefix + ".q_proj", [&] { return rows(0, d); });
    a.kv_proj = loader.packed<Linear>(prefix + ".kv_proj", [&] { return rows(d, 3 * d); });
    NEMO_CHECK(a.q_proj.out == d && a.q_proj.in == d && a.kv_proj.out == 2 * d &&
                   a.kv_proj.in == d,
               loader.file().path(), ": packed ", prefix, " projections do not match width ", d);
    a.out_proj = Linear::load(loader, prefix + ".out_proj", d, d, vjp);
    return a;
}

float MultiheadAttention::scale() const {
    return float(1.0 / std::sqrt(double(d / heads)));
}

Memory MultiheadAttention::project_memory(const Tensor& m) const {
    const int64_t rows = rows_of(m, d, "cross-attention memory");
    Memory mem{Tensor::empty({rows, 2 * d}), {}};
    kv_proj.forward(m.data(), rows, d, mem.kv.data(), 2 * d);
    if (kernels::float_precision(precision()) == kernels::Precision::bf16 &&
        kernels::bf16_dot_available() && rows > 0) {
        mem.kv16 = kernels::PackedKV::pack({mem.kv.data(), 2 * d}, {mem.kv.data() + d, 2 * d},
                                           rows, heads, int(d / heads));
        mem.kv = Tensor();  // only the panels are read from here on
    }
    return mem;
}

namespace {

// Self-attention sub-layer over `batch` row blocks of x [R, d]:
//   qkv = x (Wq; Wk; Wv)^T + b, o_b = attn(q_b, k_b, v_b), y = o Wo^T + bo + residual.
// lse [heads, R/batch] only for batch 1.
void self_attention_forward(const MultiheadAttention& a, const float* x, int64_t rows,
                            int64_t batch, float* qkv, float* o, float* lse, float* y,
                            const float* residual) {
    const int64_t d = a.d, n = rows / batch;
    const kernels::Precision form = a.q_proj.rows_form();
    if (form != kernels::Precision::f32 && a.kv_proj.rows_form() == form) {
        // x quantized or rounded once for both projections
        kernels::QuantizedRows xq(rows, d, form);
        xq.set_rows(0, rows, x, d);
        a.q_proj.forward(xq, qkv, 3 * d);
        a.kv_proj.forward(xq, qkv + d, 3 * d);
    } else {
        a.q_proj.forward(x, rows, d, qkv, 3 * d);
        a.kv_proj.forward(x, rows, d, qkv + d, 3 * d);
    }
    for (int64_t b = 0; b < batch; ++b) {
        const float* blk = qkv + b * n * 3 * d;
        kernels::attention({blk, 3 * d}, {blk + d, 3 * d}, {blk + 2 * d, 3 * d}, n, n, a.heads,
                           int(d / a.heads), a.scale(), {o + b * n * d, d}, lse, a.precision());
    }
    a.out_proj.forward(o, rows, d, y, d, Epilogue::none, residual, d);
}

// In the forward pass this was: qkv = x Wqkv^T + b; o = attn(q, k, v); y = o Wo^T + bo.
// So now: do = dy Wo; (dq, dk, dv) = attn_vjp(do); dx = dq Wq + dk Wk + dv Wv.
void self_attention_backward(const MultiheadAttention& a, const AttentionSaved& s,
                             const float* dy, float* dx) {
    const int64_t d = a.d, n = s.o.size(0);
    Tensor d_o = Tensor::empty({n, d});
    a.out_proj.backward(dy, n, d, d_o.data(), d);
    Tensor dqkv = Tensor::empty({n, 3 * d});
    const float* q = s.qkv.data();
    float* dq = dqkv.data();
    kernels::attention_backward({q, 3 * d}, {q + d, 3 * d}, {q + 2 * d, 3 * d}, {s.o.data(), d},
                                s.lse.data(), {d_o.data(), d}, n, n, a.heads, int(d / a.heads),
                                a.scale(), {dq, 3 * d}, {dq + d, 3 * d}, {dq + 2 * d, 3 * d});
    a.q_proj.backward(dqkv.data(), n, 3 * d, dx, d);
    a.kv_proj.backward(dqkv.data() + d, n, 3 * d, dx, d, true);
}

// Cross-attention sub-layer: q = x Wq^T + bq; row block b attends to memory mem[b].
// lse [heads, rows] only for one block.
void cross_attention_forward(const MultiheadAttention& a, const float* x, int64_t rows,
                             std::span<const Memory* const> mem, float* q, float* o,
                             float* lse, float* y, const float* residual) {
    const int64_t d = a.d, batch = int64_t(mem.size()), n = rows / batch;
    a.q_proj.forward(x, rows, d, q, d);
    for (int64_t b = 0; b < batch; ++b) {
        const Memory& m = *mem[size_t(b)];
        if (!m.kv16.empty()) {
            NEMO_CHECK(m.kv16.heads() == a.heads && m.kv16.head_dim() * a.heads == d,
                       "cross-attention memory ", b, " has ", m.kv16.heads(), " heads of ",
                       m.kv16.head_dim(), ", expected ", a.heads, " of ", d / a.heads);
            kernels::attention({q + b * n * d, d}, m.kv16, n, a.scale(), {o + b * n * d, d}, lse);
            continue;
        }
        NEMO_CHECK(m.kv.defined() && m.kv.size(1) == 2 * d, "cross-attention memory ", b,
                   " has K/V shape ", m.kv.defined() ? m.kv.shape_str() : "(undefined)",
                   ", expected [nk, ", 2 * d, "]");
        kernels::attention({q + b * n * d, d}, {m.kv.data(), 2 * d}, {m.kv.data() + d, 2 * d}, n,
                           m.rows(), a.heads, int(d / a.heads), a.scale(), {o + b * n * d, d},
                           lse, a.precision());
    }
    a.out_proj.forward(o, rows, d, y, d, Epilogue::none, residual, d);
}

// In the forward pass this was: q = x Wq^T + bq; o = attn(q, K, V); y = o Wo^T + bo, K/V
// constant. So now: do = dy Wo; dq = attn_vjp(do); dx = dq Wq.
void cross_attention_backward(const MultiheadAttention& a, const AttentionSaved& s,
                              const Memory& m, const float* dy, float* dx) {
    const int64_t d = a.d, n = s.o.size(0);
    NEMO_CHECK(m.kv.defined(), "cross-attention backward: the memory holds no float K/V");
    Tensor d_o = Tensor::empty({n, d});
    a.out_proj.backward(dy, n, d, d_o.data(), d);
    Tensor dq = Tensor::empty({n, d});
    kernels::attention_backward({s.qkv.data(), d}, {m.kv.data(), 2 * d},
                                {m.kv.data() + d, 2 * d}, {s.o.data(), d}, s.lse.data(),
                                {d_o.data(), d}, n, m.rows(), a.heads, int(d / a.heads),
                                a.scale(), {dq.data(), d});
    a.q_proj.backward(dq.data(), n, d, dx, d);
}

// FFN: y = linear2(gelu(linear1(x))) + residual. pre (the linear1 output before GELU) is
// kept when non-null.
void feed_forward(const Linear& l1, const Linear& l2, const float* x, int64_t rows,
                  float* pre, float* y, const float* residual) {
    if (!pre && l1.rows_form() != kernels::Precision::f32 &&
        l2.rows_form() != kernels::Precision::f32) {
        // GELU's rows reach linear2 quantized or rounded, never as floats
        kernels::QuantizedRows xq(rows, l1.in, l1.rows_form()), hq(rows, l1.out, l2.rows_form());
        xq.set_rows(0, rows, x, l1.in);
        l1.forward(xq, Epilogue::gelu, hq);
        l2.forward(hq, y, l2.out, Epilogue::none, residual, l2.out);
        return;
    }
    Tensor h = Tensor::empty({rows, l1.out});
    if (pre) {
        l1.forward(x, rows, l1.in, pre, l1.out);
        kernels::gelu(pre, h.data(), rows * l1.out);
    } else {
        l1.forward(x, rows, l1.in, h.data(), l1.out, Epilogue::gelu);
    }
    l2.forward(h.data(), rows, l2.in, y, l2.out, Epilogue::none, residual, l2.out);
}

// In the forward pass this was: a = x W1^T + b1; h = gelu(a); y = h W2^T + b2.
// So now: dh = dy W2; da = dh * gelu'(a); dx = da W1.
void feed_forward_backward(const Linear& l1, const Linear& l2, const Tensor& pre,
                           const float* dy, float* dx) {
    const int64_t rows = pre.size(0);
    Tensor da = Tensor::empty({rows, l1.out});
    l2.backward(dy, rows, l2.out, da.data(), l1.out);
    kernels::gelu_backward(pre.data(), da.data(), da.data(), rows * l1.out);
    l1.backward(da.data(), rows, l1.out, dx, l1.in);
}

// A residual sub-layer with its norm:
//   post-norm: out = LN(x + f(x));   pre-norm: out = x + f(LN(x)).
// f(in, y, residual) writes y = f(in) + residual. With `saved`, the LN input and
// statistics are kept.
template <class F>
Tensor residual_forward(const Tensor& x, const LayerNorm& norm, bool norm_first,
                        NormSaved* saved, F&& f) {
    const int64_t rows = x.size(0), d = x.size(1);
    float *mean = nullptr, *rstd = nullptr;
    if (saved) {
        saved->mean = Tensor::empty({rows});
        saved->rstd = Tensor::empty({rows});
        mean = saved->mean.data();
        rstd = saved->rstd.data();
    }
    Tensor y = Tensor::empty({rows, d});
    if (norm_first) {
        Tensor u = Tensor::empty({rows, d});
        norm.forward(x.data(), d, rows, u.data(), d, mean, rstd);
        if (saved) saved->x = x;
        f(u.data(), y.data(), x.data());
        return y;
    }
    f(x.data(), y.data(), x.data());
    if (!saved) {
        norm.forward(y.data(), d, rows, y.data(), d);
        return y;
    }
    saved->x = y;
    Tensor out = Tensor::empty({rows, d});
    norm.forward(y.data(), d, rows, out.data(), d, mean, rstd);
    return out;
}

// In the forward pass this was (post-norm) out = LN(h), h = x + f(x), so now
// dh = LN_vjp(dy), dx = dh + f_vjp(dh); or (pre-norm) out = x + f(u), u = LN(x), so now
// dx = dy + LN_vjp(f_vjp(dy)). fb(dout, din) overwrites din with f's VJP.
template <class FB>
Tensor residual_backward(const Tensor& dy, const LayerNorm& norm, bool norm_first,
                         const NormSaved& s, FB&& fb) {
    const int64_t rows = dy.size(0), d = dy.size(1);
    Tensor dx = Tensor::empty({rows, d});
    float* px = dx.data();
    if (norm_first) {
        Tensor du = Tensor::empty({rows, d});
        fb(dy.data(), du.data());
        norm.backward(s.x.data(), d, rows, s.mean.data(), s.rstd.data(), du.data(), d, px, d);
        const float* pd = dy.data();
        for (int64_t i = 0; i < rows * d; ++i) px[i] += pd[i];
        return dx;
    }
    Tensor dh = Tensor::empty({rows, d});
    norm.backward(s.x.data(), d, rows, s.mean.data(), s.rstd.data(), dy.data(), d, dh.data(),
                  d);
    fb(dh.data(), px);
    const float* ph = dh.data();
    for (int64_t i = 0; i < rows * d; ++i) px[i] += ph[i];
    return dx;
}

int64_t check_tokens(const Tensor& x, int64_t d, int64_t batch, const char* layer) {
    NEMO_CHECK(x.dim() == 2 && x.size(1) == d, layer, ": tokens must be [rows, ", d, "], got ",
               x.shape_str());
    NEMO_CHECK(batch >= 1 && x.size(0) % batch == 0, layer, ": ", x.size(0),
               " rows do not split into ", batch, " blocks");
    return x.size(0);
}

std::span<const Memory* const> one(const Memory* const& m) { return {&m, 1}; }

Tensor ff_block(const Linear& l1, const Linear& l2, const LayerNorm& norm, bool norm_first,
                const Tensor& x, NormSaved* ns, Tensor* ff_pre) {
    const int64_t rows = x.size(0);
    if (ff_pre) *ff_pre = Tensor::empty({rows, l1.out});
    return residual_forward(x, norm, norm_first, ns, [&](const float* in, float* y,
                                                         const float* r) {
        feed_forward(l1, l2, in, rows, ff_pre ? ff_pre->data() : nullptr, y, r);
    });
}

Tensor ff_block_backward(const Linear& l1, const Linear& l2, const LayerNorm& norm,
                         bool norm_first, const NormSaved& ns, const Tensor& ff_pre,
                         const Tensor& dy) {
    return residual_backward(dy, norm, norm_first, ns, [&](const float* dout, float* din) {
        feed_forward_backward(l1, l2, ff_pre, dout, din);
    });
}

Tensor sa_block(const MultiheadAttention& a, const LayerNorm& norm, bool norm_first,
                const Tensor& x, int64_t batch, NormSaved* ns, AttentionSaved* as) {
    const int64_t rows = x.size(0), d = a.d;
    Tensor qkv = Tensor::empty({rows, 3 * d}), o = Tensor::empty({rows, d}), lse;
    if (as) lse = Tensor::empty({int64_t(a.heads), rows});
    Tensor y = residual_forward(x, norm, norm_first, ns, [&](const float* in, float* out,
                                                             const float* r) {
        self_attention_forward(a, in, rows, batch, qkv.data(), o.data(),
                               as ? lse.data() : nullptr, out, r);
    });
    if (as) *as = AttentionSaved{qkv, o, lse};
    return y;
}

Tensor sa_block_backward(const MultiheadAttention& a, const LayerNorm& norm, bool norm_first,
                         const NormSaved& ns, const AttentionSaved& as, const Tensor& dy) {
    return residual_backward(dy, norm, norm_first, ns, [&](const float* dout, float* din) {
        self_attention_backward(a, as, dout, din);
    });
}

Tensor ca_block(const MultiheadAttention& a, const LayerNorm& norm, bool norm_first,
                const Tensor& x, std::span<const Memory* const> mem, NormSaved* ns,
                AttentionSaved* as) {
    const int64_t rows = x.size(0), d = a.d;
    Tensor q = Tensor::empty({rows, d}), o = Tensor::empty({rows, d}), lse;
    if (as) lse = Tensor::empty({int64_t(a.heads), rows});
    Tensor y = residual_forward(x, norm, norm_first, ns, [&](const float* in, float* out,
                                                             const float* r) {
        cross_attention_forward(a, in, rows, mem, q.data(), o.data(),
                                as ? lse.data() : nullptr, out, r);
    });
    if (as) *as = AttentionSaved{q, o, lse};
    return y;
}

Tensor ca_block_backward(const MultiheadAttention& a, const LayerNorm& norm, bool norm_first,
                         const NormSaved& ns, const AttentionSaved& as, const Memory& m,
                         const Tensor& dy) {
    return residual_backward(dy, norm, norm_first, ns, [&](const float* dout, float* din) {
        cross_attention_backward(a, as, m, dout, din);
    });
}

void check_memories(std::span<const Memory* const> mem, int64_t rows, const char* layer) {
    NEMO_CHECK(!mem.empty(), layer, ": no cross-attention memory given");
    NEMO_CHECK(rows % int64_t(mem.size()) == 0, layer, ": ", rows, " rows do not split into ",
               mem.size(), " blocks (one per memory)");
}

}  // namespace

// ---------------------------------------------------------------------------------------
// SelfLayer

SelfLayer SelfLayer::load(weights::Loader& loader, const std::string& prefix, bool norm_first,
                          bool vjp) {
    SelfLayer l;
    l.norm_first = norm_first;
    l.linear1 = Linear::load(loader, prefix + ".linear1", -1, -1, vjp);
    const int64_t d = l.linear1.in;
    l.linear2 = Linear::load(loader, prefix + ".linear2", d, l.linear1.out, vjp);
    l.self_attn = MultiheadAttention::load(loader, prefix + ".self_attn", d, vjp);
    l.norm1 = LayerNorm::load(loader, prefix + ".norm1", kTransformerNormEps, d);
    l.norm2 = LayerNorm::load(loader, prefix + ".norm2", kTransformerNormEps, d);
    return l;
}

Tensor SelfLayer::forward(const Tensor& x, int64_t batch) const {
    check_tokens(x, self_attn.d, batch, "self layer");
    Tensor h = sa_block(self_attn, norm1, norm_first, x, batch, nullptr, nullptr);
    return ff_block(linear1, linear2, norm2, norm_first, h, nullptr, nullptr);
}

Tensor SelfLayer::forward(const Tensor& x, Saved& s) const {
    check_tokens(x, self_attn.d, 1, "self layer");
    Tensor h = sa_block(self_attn, norm1, norm_first, x, 1, &s.n1, &s.sa);
    return ff_block(linear1, linear2, norm2, norm_first, h, &s.n2, &s.ff_pre);
}

Tensor SelfLayer::backward(const Saved& s, const Tensor& dy) const {
    check_tokens(dy, self_attn.d, 1, "self layer backward");
    Tensor dh = ff_block_backward(linear1, linear2, norm2, norm_first, s.n2, s.ff_pre, dy);
    return sa_block_backward(self_attn, norm1, norm_first, s.n1, s.sa, dh);
}

// ---------------------------------------------------------------------------------------
// CrossLayer

CrossLayer CrossLayer::load(weights::Loader& loader, const std::string& prefix,
                            bool norm_first, bool vjp) {
    CrossLayer l;
    l.norm_first = norm_first;
    l.linear1 = Linear::load(loader, prefix + ".linear1", -1, -1, vjp);
    const int64_t d = l.linear1.in;
    l.linear2 = Linear::load(loader, prefix + ".linear2", d, l.linear1.out, vjp);
    l.multihead_attn = MultiheadAttention::load(loader, prefix + ".multihead_attn", d, vjp);
    l.norm2 = LayerNorm::load(loader, prefix + ".norm2", kTransformerNormEps, d);
    l.norm3 = LayerNorm::load(loader, prefix + ".norm3", kTransformerNormEps, d);
    return l;
}

Tensor CrossLayer::forward(const Tensor& x, std::span<const Memory* const> mem) const {
    check_memories(mem, x.size(0), "cross layer");
    check_tokens(x, multihead_attn.d, int64_t(mem.size()), "cross layer");
    Tensor h = ca_block(multihead_attn, norm2, norm_first, x, mem, nullptr, nullptr);
    return ff_block(linear1, linear2, norm3, norm_first, h, nullptr, nullptr);
}

Tensor CrossLayer::forward(const Tensor& x, const Memory& m) const {
    const Memory* p = &m;
    return forward(x, one(p));
}

Tensor CrossLayer::forward(const Tensor& x, const Memory& m, Saved& s) const {
    check_tokens(x, multihead_attn.d, 1, "cross layer");
    const Memory* p = &m;
    Tensor h = ca_block(multihead_attn, norm2, norm_first, x, one(p), &s.n2, &s.ca);
    return ff_block(linear1, linear2, norm3, norm_first, h, &s.n3, &s.ff_pre);
}

Tensor CrossLayer::backward(const Saved& s, const Memory& m, const Tensor& dy) const {
    check_tokens(dy, multihead_attn.d, 1, "cross layer backward");
    Tensor dh = ff_block_backward(linear1, linear2, norm3, norm_first, s.n3, s.ff_pre, dy);
    return ca_block_backward(multihead_attn, norm2, norm_first, s.n2, s.ca, m, dh);
}

// ---------------------------------------------------------------------------------------
// DecoderLayer

DecoderLayer DecoderLayer::load(weights::Loader& loader, const std::string& prefix,
                                bool norm_first, bool vjp) {
    DecoderLayer l;
    l.norm_first = norm_first;
    l.linear1 = Linear::load(loader, prefix + ".linear1", -1, -1, vjp);
    const int64_t d = l.linear1.in;
    l.linear2 = Linear::load(loader, prefix + ".linear2", d, l.linear1.out, vjp);
    l.self_attn = MultiheadAttention::load(loader, prefix + ".self_attn", d, vjp);
    l.multihead_attn = MultiheadAttention::load(loader, prefix + ".multihead_attn", d, vjp);
    l.norm1 = LayerNorm::load(loader, prefix + ".norm1", kTransformerNormEps, d);
    l.norm2 = LayerNorm::load(loader, prefix + ".norm2", kTransformerNormEps, d);
    l.norm3 = LayerNorm::load(loader, prefix + ".norm3", kTransformerNormEps, d);
    return l;
}

Tensor DecoderLayer::forward(const Tensor& x, std::span<const Memory* const> mem) const {
    check_memories(mem, x.size(0), "decoder layer");
    const int64_t batch = int64_t(mem.size());
    check_tokens(x, self_attn.d, batch, "decoder layer");
    Tensor h = sa_block(self_attn, norm1, norm_first, x, batch, nullptr, nullptr);
    h = ca_block(multihead_attn, norm2, norm_first, h, mem, nullptr, nullptr);
    return ff_block(linear1, linear2, norm3, norm_first, h, nullptr, nullptr);
}

Tensor DecoderLayer::forward(const Tensor& x, const Memory& m) const {
    const Memory* p = &m;
    return forward(x, one(p));
}

Tensor DecoderLayer::forward(const Tensor& x, const Memory& m, Saved& s) const {
    check_tokens(x, self_attn.d, 1, "decoder layer");
    const Memory* p = &m;
    Tensor h = sa_block(self_attn, norm1, norm_first, x, 1, &s.n1, &s.sa);
    h = ca_block(multihead_attn, norm2, norm_first, h, one(p), &s.n2, &s.ca);
    return ff_block(linear1, linear2, norm3, norm_first, h, &s.n3, &s.ff_pre);
}

Tensor DecoderLayer::backward(const Saved& s, const Memory& m, const Tensor& dy) const {
    check_tokens(dy, self_attn.d, 1, "decoder layer backward");
    Tensor dh = ff_block_backward(linear1, linear2, norm3, norm_first, s.n3, s.ff_pre, dy);
    dh = ca_block_backward(multihead_attn, norm2, norm_first, s.n2, s.ca, m, dh);
    return sa_block_backward(self_attn, norm1, norm_first, s.n1, s.sa, dh);
}

}  // namespace nemo::nets
