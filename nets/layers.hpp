#pragma once
// Module wrappers over the kernels: Linear and LayerNorm, filled once from a
// weights::Loader by their checkpoint names (`<prefix>.weight`, `<prefix>.bias`).
// Buffers are row-major; ld* are row strides in elements. Each forward has its
// vector-Jacobian product (w.r.t. the input only: nothing is trained here) next to it.
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>

#include "core/tensor.hpp"
#include "kernels/gemm.hpp"
#include "weights/loader.hpp"

namespace nemo::nets {

// torch.nn.Linear: y = x W^T + b, W [out, in].
struct Linear {
    kernels::PackedWeights packed;    // W, packed for kernels::linear
    // W^T [in, out] packed for backward(), made from `packed` on the first backward() (so a
    // process that only decodes never holds it); null unless loaded with vjp=true.
    struct Transposed {
        std::once_flag once;
        kernels::PackedWeights w;
    };
    std::shared_ptr<Transposed> packed_t;
    Tensor bias;                    // [out]
    int64_t in = 0, out = 0;

    // `<prefix>.weight` [out, in], `<prefix>.bias` [out]; -1 takes the size from the file.
    // vjp=true allows backward(). One packed operator, key `<prefix>`.
    static Linear load(weights::Loader& loader, const std::string& prefix, int64_t out = -1,
                       int64_t in = -1, bool vjp = false);
    // From already-loaded W [out, in] and b [out] (e.g. row blocks of an MHA in_proj).
    // precision: how W is packed (kernels::Precision), f32 whenever vjp.
    static Linear from(const Tensor& w, const Tensor& b, bool vjp,
                       kernels::Precision precision = kernels::Precision::f32);
    // Its parts under `key` for a pre-packed file (Loader::packed), and back from them.
    void store(kernels::PackSink& sink, const std::string& key) const;
    static Linear restore(const kernels::PackSource& source, const std::string& key);

    // y[m, out] = ep(x[m, in] W^T + b) (+ residual[m, out]). residual may alias y.
    void forward(const float* x, int64_t m, int64_t ldx, float* y, int64_t ldy,
                 kernels::Epilogue ep = kernels::Epilogue::none,
                 const float* residual = nullptr, int64_t ldr = 0) const;
    // Same over a tensor whose last axis is `in`; returns [..., out].
    Tensor forward(const Tensor& x, kernels::Epilogue ep = kernels::Epilogue::none) const;
    // The form of rows the forwards below take from their producer (kernels::rows_form:
    // int8, or bf16 on a CPU with bf16 dot products); f32 when the layer takes floats only.
    kernels::Precision rows_form() const { return kernels::rows_form(packed); }
    void forward(const kernels::QuantizedRows& x, float* y, int64_t ldy,
                 kernels::Epilogue ep = kernels::Epilogue::none,
                 const float* residual = nullptr, int64_t ldr = 0) const;
    // y = ep(x W^T + b) in y's form, for a layer whose output feeds only products of that form.
    void forward(const kernels::QuantizedRows& x, kernels::Epilogue ep,
                 kernels::QuantizedRows& y) const;
    // VJP: dx[m, in] = dy[m, out] W, added to dx when accumulate. Needs vjp=true at load.
    void backward(const float* dy, int64_t m, int64_t lddy, float* dx, int64_t lddx,
                  bool accumulate = false) const;
};

// torch.nn.LayerNorm over the last axis, with affine gamma/beta.
struct LayerNorm {
    Tensor gamma, beta;  // [dim]
    float eps = 1e-5f;
    int64_t dim = 0;

    // `<prefix>.weight`, `<prefix>.bias` [dim]; dim -1 takes it from the file.
    static LayerNorm load(weights::Loader& loader, const std::string& prefix, float eps,
                          int64_t dim = -1);

    // y = LN(x) per row; mean/rstd ([rows]) are written when non-null. y may alias x.
    void forward(const float* x, int64_t ldx, int64_t rows, float* y, int64_t ldy,
                 float* mean = nullptr, float* rstd = nullptr) const;
    Tensor forward(const Tensor& x) const;
    // The same, each row also made into q's form for the next product (y may be null).
    void forward(const float* x, int64_t ldx, int64_t rows, float* y, int64_t ldy,
                 kernels::QuantizedRows& q) const;
    // VJP w.r.t. x given the forward's input x and statistics. dx may alias dy.
    void backward(const float* x, int64_t ldx, int64_t rows, const float* mean,
                  const float* rstd, const float* dy, int64_t lddy, float* dx,
                  int64_t lddx) const;
};

// Rows of a tensor viewed as a matrix with `cols` columns (checks the last axis).
int64_t rows_of(const Tensor& x, int64_t cols, const char* what);

}  // namespace nemo::nets
