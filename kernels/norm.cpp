// LayerNorm forward and its VJP, one row per OpenMP iteration. Statistics are taken in
// two passes (mean, then centred squares) in float with SIMD partial sums, which keeps
// the variance accurate for rows with a large mean.
#include "kernels/norm.hpp"

#include <cmath>
#include <utility>

#include "core/error.hpp"
#include "kernels/gemm.hpp"
#include "kernels/scratch.hpp"

namespace nemo::kernels {
namespace {

// One row: yr = LN(xr); returns {mean, rstd}.
inline std::pair<float, float> norm_row(const float* xr, int64_t cols, const float* gamma,
                                        const float* beta, float eps, float* yr) {
    const float inv_n = 1.0f / float(cols);
    float s = 0.0f;
#pragma omp simd reduction(+ : s)
    for (int64_t j = 0; j < cols; ++j) s += xr[j];
    const float mu = s * inv_n;
    float ss = 0.0f;
#pragma omp simd reduction(+ : ss)
    for (int64_t j = 0; j < cols; ++j) ss += (xr[j] - mu) * (xr[j] - mu);
    const float rs = 1.0f / std::sqrt(ss * inv_n + eps);
#pragma omp simd
    for (int64_t j = 0; j < cols; ++j) yr[j] = (xr[j] - mu) * rs * gamma[j] + beta[j];
    return {mu, rs};
}

}  // namespace

void layernorm(const float* x, int64_t ldx, int64_t rows, int64_t cols, const float* gamma,
               const float* beta, float eps, float* y, int64_t ldy, float* mean, float* rstd) {
#pragma omp parallel for schedule(static) if (rows * cols > 32768)
    for (int64_t r = 0; r < rows; ++r) {
        const auto [mu, rs] = norm_row(x + r * ldx, cols, gamma, beta, eps, y + r * ldy);
        if (mean) mean[r] = mu;
        if (rstd) rstd[r] = rs;
    }
}

void layernorm(const float* x, int64_t ldx, int64_t rows, int64_t cols, const float* gamma,
               const float* beta, float eps, float* y, int64_t ldy, QuantizedRows& q) {
    NEMO_CHECK(q.m() >= rows && q.k() == cols, "layernorm: quantized output [", q.m(), ", ",
               q.k(), "] for ", rows, " rows of ", cols);
#pragma omp parallel for schedule(static) if (rows * cols > 32768)
    for (int64_t r = 0; r < rows; ++r) {
        // Without y, the row is normalised in the thread's scratch, still in L1 when quantized.
        float* yr = y ? y + r * ldy : scratch(Scratch::norm_row, size_t(cols));
        norm_row(x + r * ldx, cols, gamma, beta, eps, yr);
        q.set_row(r, yr);
    }
}

void layernorm_backward(const float* x, int64_t ldx, int64_t rows, int64_t cols,
                        const float* gamma, const float* mean, const float* rstd,
                        const float* dy, int64_t lddy, float* dx, int64_t lddx) {
    const float inv_n = 1.0f / float(cols);
#pragma omp parallel for schedule(static) if (rows * cols > 32768)
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * ldx;
        const float* dyr = dy + r * lddy;
        float* dxr = dx + r * lddx;
        const float mu = mean[r], rs = rstd[r];
        // forward: xhat = (x - mu) rs, y = xhat g + b. With gy = dy g:
        // dx = rs (gy - mean(gy) - xhat mean(gy xhat)).
        float sg = 0.0f, sgx = 0.0f;
#pragma omp simd reduction(+ : sg, sgx)
        for (int64_t j = 0; j < cols; ++j) {
            const float gy = dyr[j] * gamma[j];
            sg += gy;
            sgx += gy * (xr[j] - mu) * rs;
        }
        const float mg = sg * inv_n, mgx = sgx * inv_n;
#pragma omp simd
        for (int64_t j = 0; j < cols; ++j) {
            const float xhat = (xr[j] - mu) * rs;
            dxr[j] = rs * (dyr[j] * gamma[j] - mg - xhat * mgx);
        }
    }
}

}  // namespace nemo::kernels
