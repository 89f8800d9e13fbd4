// LayerNorm forward and its VJP, one row per OpenMP iteration. Statistics are taken in
// two passes (mean, then centred squares) in float with SIMD partial sums, which keeps
// the variance accurate for rows with a large mean.
#include "kernels/norm.hpp"

#include <cmath>

namespace nemo::kernels {

void layernorm(const float* x, int64_t ldx, int64_t rows, int64_t cols, const float* gamma,
               const float* beta, float eps, float* y, int64_t ldy, float* mean, float* rstd) {
    const float inv_n = 1.0f / float(cols);
#pragma omp parallel for schedule(static) if (rows * cols > 32768)
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * ldx;
        float* yr = y + r * ldy;
        float s = 0.0f;
#pragma omp simd reduction(+ : s)
        for (int64_t j = 0; j < cols; ++j) s += xr[j];
        const float mu = s * inv_n;
        float ss = 0.0f;
#pragma omp simd reduction(+ : ss)
        for (int64_t j = 0; j < cols; ++j) ss += (xr[j] - mu) * (xr[j] - mu);
        const float rs = 1.0f / std::sqrt(ss * inv_n + eps);
        if (mean) mean[r] = mu;
        if (rstd) rstd[r] = rs;
#pragma omp simd
        for (int64_t j = 0; j < cols; ++j) yr[j] = (xr[j] - mu) * rs * gamma[j] + beta[j];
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
