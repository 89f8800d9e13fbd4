// Straightforward correct implementation; the tuned SIMD path replaces it (issue 3).
#include "kernels/gemm.hpp"

#include <cmath>
#include <cstring>

#include "core/error.hpp"

namespace nemo::kernels {

PackedWeights PackedWeights::pack(const float* w, int64_t n, int64_t k) {
    PackedWeights p;
    p.n_ = n;
    p.k_ = k;
    p.data_ = std::shared_ptr<float[]>(new float[size_t(n * k)]);
    std::memcpy(p.data_.get(), w, size_t(n * k) * sizeof(float));
    return p;
}

static float apply(Epilogue ep, float v) {
    switch (ep) {
        case Epilogue::none: return v;
        case Epilogue::relu: return v > 0 ? v : 0;
        case Epilogue::gelu: return 0.5f * v * (1.0f + std::erf(v * 0.70710678118654752f));
        case Epilogue::leaky_relu: return v > 0 ? v : 0.01f * v;
    }
    return v;
}

void linear(const float* x, int64_t m, int64_t ldx, const PackedWeights& w, const float* bias,
            float* y, int64_t ldy, Epilogue ep, const float* residual, int64_t ldr) {
    const int64_t n = w.n(), k = w.k();
#pragma omp parallel for
    for (int64_t i = 0; i < m; ++i)
        for (int64_t j = 0; j < n; ++j) {
            float s = bias ? bias[j] : 0.0f;
            const float* wr = w.data() + j * k;
            for (int64_t p = 0; p < k; ++p) s += x[i * ldx + p] * wr[p];
            s = apply(ep, s);
            if (residual) s += residual[i * ldr + j];
            y[i * ldy + j] = s;
        }
}

void gemm(bool trans_a, bool trans_b, int64_t m, int64_t n, int64_t k, float alpha,
          const float* a, int64_t lda, const float* b, int64_t ldb, float beta, float* c,
          int64_t ldc) {
#pragma omp parallel for
    for (int64_t i = 0; i < m; ++i)
        for (int64_t j = 0; j < n; ++j) {
            float s = 0;
            for (int64_t p = 0; p < k; ++p)
                s += (trans_a ? a[p * lda + i] : a[i * lda + p]) *
                     (trans_b ? b[j * ldb + p] : b[p * ldb + j]);
            c[i * ldc + j] = alpha * s + (beta == 0.0f ? 0.0f : beta * c[i * ldc + j]);
        }
}

}  // namespace nemo::kernels
