#include "nets/layers.hpp"

#include <algorithm>

#include "core/error.hpp"
#include "kernels/norm.hpp"

namespace nemo::nets {

int64_t rows_of(const Tensor& x, int64_t cols, const char* what) {
    NEMO_CHECK(x.defined() && x.dim() >= 1 && x.size(-1) == cols, what, ": expected a tensor [..., ",
               cols, "], got ", x.defined() ? x.shape_str() : std::string("(undefined)"));
    return x.numel() / cols;
}

Linear Linear::from(const Tensor& w, const Tensor& b, bool vjp, kernels::Precision precision) {
    Linear l;
    l.out = w.size(0);
    l.in = w.size(1);
    // The encoder's gradient path (the layers with a VJP) stays f32 in both directions:
    // bf16 there moves the surface points 6x more (docs/performance.md, "bf16") for no
    // measurable time.
    l.packed = kernels::PackedWeights::pack(w.data(), l.out, l.in,
                                            vjp ? kernels::Precision::f32 : precision);
    l.bias = b;
    if (vjp) l.packed_t = std::make_shared<Transposed>();
    return l;
}

void Linear::store(kernels::PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {out, in, packed_t ? 1 : 0});
    sink.weights(key + "@w", packed);
    sink.floats(key + "@bias", bias.values());
}

Linear Linear::restore(const kernels::PackSource& source, const std::string& key) {
    const auto d = source.ints(key + "@dims", 3);
    kernels::expect_dims(d[0] > 0 && d[1] > 0 && (d[2] == 0 || d[2] == 1), key, d);
    Linear l;
    l.out = d[0];
    l.in = d[1];
    l.packed = source.weights(key + "@w");
    kernels::expect_shape(l.packed, l.out, l.in, key + "@w");
    const std::vector<float> b = source.floats(key + "@bias", l.out);
    l.bias = Tensor({l.out});
    std::copy(b.begin(), b.end(), l.bias.data());
    if (d[2]) l.packed_t = std::make_shared<Transposed>();
    return l;
}

Linear Linear::load(weights::Loader& loader, const std::string& prefix, int64_t out, int64_t in,
                    bool vjp) {
    Linear l = loader.packed<Linear>(prefix, [&] {
        const Tensor w = loader.take_view(prefix + ".weight", {out, in});
        const Tensor b = loader.take(prefix + ".bias", {w.size(0)});
        return from(w, b, vjp, loader.precision());
    });
    // A restored layer meets the same expectations as one read from the checkpoint.
    NEMO_CHECK((out < 0 || l.out == out) && (in < 0 || l.in == in) && bool(l.packed_t) == vjp,
               loader.file().path(), ": packed layer ", prefix, " is [", l.out, ", ", l.in,
               "], expected [", out, ", ", in, "]");
    return l;
}

void Linear::forward(const float* x, int64_t m, int64_t ldx, float* y, int64_t ldy,
                     kernels::Epilogue ep, const float* residual, int64_t ldr) const {
    kernels::linear(x, m, ldx, packed, bias.data(), y, ldy, ep, residual, ldr);
}

void Linear::forward(const kernels::QuantizedRows& x, float* y, int64_t ldy, kernels::Epilogue ep,
                     const float* residual, int64_t ldr) const {
    kernels::linear(x, packed, bias.data(), y, ldy, ep, residual, ldr);
}

void Linear::forward(const kernels::QuantizedRows& x, kernels::Epilogue ep,
                     kernels::QuantizedRows& y) const {
    kernels::linear(x, packed, bias.data(), ep, y);
}

Tensor Linear::forward(const Tensor& x, kernels::Epilogue ep) const {
    const int64_t m = rows_of(x, in, "Linear input");
    std::vector<int64_t> shape = x.shape();
    shape.back() = out;
    Tensor y = Tensor::empty(shape);
    forward(x.data(), m, in, y.data(), out, ep);
    return y;
}

void Linear::backward(const float* dy, int64_t m, int64_t lddy, float* dx, int64_t lddx,
                      bool accumulate) const {
    NEMO_CHECK(packed_t != nullptr, "Linear::backward: weights were loaded without vjp=true");
    std::call_once(packed_t->once, [&] { packed_t->w = packed.transposed(); });
    // y = x W^T  =>  dx = dy W = dy (W^T)^T: a linear() with the packed transpose.
    kernels::linear(dy, m, lddy, packed_t->w, nullptr, dx, lddx, kernels::Epilogue::none,
                    accumulate ? dx : nullptr, lddx);
}

LayerNorm LayerNorm::load(weights::Loader& loader, const std::string& prefix, float eps,
                          int64_t dim) {
    LayerNorm n;
    n.gamma = loader.take(prefix + ".weight", {dim});
    n.beta = loader.take(prefix + ".bias", {n.gamma.size(0)});
    n.eps = eps;
    n.dim = n.gamma.size(0);
    return n;
}

void LayerNorm::forward(const float* x, int64_t ldx, int64_t rows, float* y, int64_t ldy,
                        float* mean, float* rstd) const {
    kernels::layernorm(x, ldx, rows, dim, gamma.data(), beta.data(), eps, y, ldy, mean, rstd);
}

void LayerNorm::forward(const float* x, int64_t ldx, int64_t rows, float* y, int64_t ldy,
                        kernels::QuantizedRows& q) const {
    kernels::layernorm(x, ldx, rows, dim, gamma.data(), beta.data(), eps, y, ldy, q);
}

Tensor LayerNorm::forward(const Tensor& x) const {
    const int64_t rows = rows_of(x, dim, "LayerNorm input");
    Tensor y = Tensor::empty(x.shape());
    forward(x.data(), dim, rows, y.data(), dim);
    return y;
}

void LayerNorm::backward(const float* x, int64_t ldx, int64_t rows, const float* mean,
                         const float* rstd, const float* dy, int64_t lddy, float* dx,
                         int64_t lddx) const {
    kernels::layernorm_backward(x, ldx, rows, dim, gamma.data(), mean, rstd, dy, lddy, dx,
                                lddx);
}

}  // namespace nemo::nets
