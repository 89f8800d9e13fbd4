#pragma once
// LayerNorm over the last axis (torch.nn.LayerNorm semantics, biased variance).
#include <cstdint>

namespace nemo::kernels {

// y = (x - mean) * rstd * gamma + beta per row. mean/rstd ([rows]) are written when
// non-null, for layernorm_backward. y may alias x.
void layernorm(const float* x, int64_t ldx, int64_t rows, int64_t cols, const float* gamma,
               const float* beta, float eps, float* y, int64_t ldy, float* mean = nullptr,
               float* rstd = nullptr);

class QuantizedRows;
// The same with each row of y made into row i of q (q.k() == cols) in q's form (quantized
// to int8 or rounded to bf16) for the next product, in the same pass; y may be null (then
// only q is written).
void layernorm(const float* x, int64_t ldx, int64_t rows, int64_t cols, const float* gamma,
               const float* beta, float eps, float* y, int64_t ldy, QuantizedRows& q);

// dx = VJP of layernorm w.r.t. x given dy (overwritten). gamma/beta gradients are not
// needed at inference and not computed. dx may alias dy.
void layernorm_backward(const float* x, int64_t ldx, int64_t rows, int64_t cols,
                        const float* gamma, const float* mean, const float* rstd,
                        const float* dy, int64_t lddy, float* dx, int64_t lddx);

}  // namespace nemo::kernels
