// Elementwise maps. Memory-bound: one parallel loop per call, split across threads only
// when the array is large enough to amortise the fork. erf comes from the active ISA's
// vectorised kernel (kernels/microkernels.hpp), applied block by block in cache.
#include "kernels/activations.hpp"

#include <algorithm>
#include <cmath>

#include "kernels/microkernels.hpp"

namespace nemo::kernels {

namespace {

constexpr int64_t kParallelMin = 1 << 15;
constexpr float kInvSqrt2 = 0.70710678118654752f;
constexpr float kInvSqrt2Pi = 0.39894228040143268f;

template <class F>
void map(const float* x, float* y, int64_t n, F f) {
#pragma omp parallel for simd schedule(static) if (n > kParallelMin)
    for (int64_t i = 0; i < n; ++i) y[i] = f(x[i]);
}

template <class F>
void map2(const float* a, const float* b, float* y, int64_t n, F f) {
#pragma omp parallel for simd schedule(static) if (n > kParallelMin)
    for (int64_t i = 0; i < n; ++i) y[i] = f(a[i], b[i]);
}

// For each block of x: e = erf(x / sqrt 2) into a stack buffer, then out[i] = f(i, e[i]).
template <class F>
void with_erf(const float* x, int64_t n, F f) {
    constexpr int64_t kBlock = 2048;
    const auto erf = detail::active_kernels().erf;
#pragma omp parallel for schedule(static) if (n > kParallelMin)
    for (int64_t b0 = 0; b0 < n; b0 += kBlock) {
        const int64_t nb = std::min(kBlock, n - b0);
        float e[kBlock];
#pragma omp simd
        for (int64_t i = 0; i < nb; ++i) e[i] = x[b0 + i] * kInvSqrt2;
        erf(e, e, nb);
#pragma omp simd
        for (int64_t i = 0; i < nb; ++i) f(b0 + i, e[i]);
    }
}

}  // namespace

void gelu(const float* x, float* y, int64_t n) {
    with_erf(x, n, [=](int64_t i, float e) { y[i] = 0.5f * x[i] * (1.0f + e); });
}

void gelu_backward(const float* x, const float* dy, float* dx, int64_t n) {
    // d/dx [x Phi(x)] = Phi(x) + x phi(x)
    with_erf(x, n, [=](int64_t i, float e) {
        const float v = x[i];
        dx[i] = dy[i] * (0.5f * (1.0f + e) + v * kInvSqrt2Pi * std::exp(-0.5f * v * v));
    });
}

void relu(const float* x, float* y, int64_t n) {
    map(x, y, n, [](float v) { return v > 0.0f ? v : 0.0f; });
}

void leaky_relu(const float* x, float* y, int64_t n, float slope) {
    map(x, y, n, [slope](float v) { return v > 0.0f ? v : slope * v; });
}

void sigmoid(const float* x, float* y, int64_t n) {
    map(x, y, n, [](float v) { return 1.0f / (1.0f + std::exp(-v)); });
}

void tanh(const float* x, float* y, int64_t n) {
    map(x, y, n, [](float v) { return std::tanh(v); });
}

void softplus(const float* x, float* y, int64_t n) {
    // torch.nn.functional.softplus(beta=1, threshold=20): linear above the threshold.
    map(x, y, n, [](float v) { return v > 20.0f ? v : std::log1p(std::exp(v)); });
}

void tanh_backward(const float* t, const float* dy, float* dx, int64_t n) {
    map2(t, dy, dx, n, [](float tv, float g) { return g * (1.0f - tv * tv); });
}

void softmax_rows(float* x, int64_t rows, int64_t cols) {
#pragma omp parallel for schedule(static) if (rows * cols > kParallelMin)
    for (int64_t r = 0; r < rows; ++r) {
        float* xr = x + r * cols;
        float mx = -INFINITY;
#pragma omp simd reduction(max : mx)
        for (int64_t j = 0; j < cols; ++j) mx = std::fmax(mx, xr[j]);
        float s = 0.0f;
#pragma omp simd reduction(+ : s)
        for (int64_t j = 0; j < cols; ++j) {
            xr[j] = std::exp(xr[j] - mx);
            s += xr[j];
        }
        const float inv = 1.0f / s;
#pragma omp simd
        for (int64_t j = 0; j < cols; ++j) xr[j] *= inv;
    }
}

}  // namespace nemo::kernels
