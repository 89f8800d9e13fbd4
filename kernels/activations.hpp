#pragma once
// Elementwise maps over n contiguous floats (y may alias x), and their VJPs.
#include <cstdint>

namespace nemo::kernels {

void gelu(const float* x, float* y, int64_t n);  // exact: 0.5 x (1 + erf(x / sqrt 2))
// dx = dy * gelu'(x). dx may alias dy.
void gelu_backward(const float* x, const float* dy, float* dx, int64_t n);
void relu(const float* x, float* y, int64_t n);
void leaky_relu(const float* x, float* y, int64_t n, float slope);
void sigmoid(const float* x, float* y, int64_t n);
void tanh(const float* x, float* y, int64_t n);
void softplus(const float* x, float* y, int64_t n);  // torch: beta 1, threshold 20
// dx = dy * (1 - tanh(x)^2), given t = tanh(x). dx may alias dy.
void tanh_backward(const float* t, const float* dy, float* dx, int64_t n);
// Softmax of each row of x[rows, cols] in place.
void softmax_rows(float* x, int64_t rows, int64_t cols);

}  // namespace nemo::kernels
