// Attention forward with online softmax on the ISA's register tile, and its VJP.
//
// Forward, per head and block of kBq queries, over blocks of bk keys (K and V are read
// in place; only the query block is packed):
//   S^T[bk, bq] = K_blk (Q_blk * scale * log2 e)^T  (base-2 scores, keys as rows, so that
//                 S^T is directly the "A" operand of the next product: no repacking)
//   online softmax down the columns of S^T (running max m, sum l, correction corr)
//   O[bq, d] = O * corr + P V_blk
// and finally O / l, lse = (m + log2 l) ln 2.
#include "kernels/attention.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "core/error.hpp"
#include "kernels/gemm.hpp"
#include "kernels/microkernels.hpp"

namespace nemo::kernels {
namespace {

using detail::IsaKernels;
using detail::kPanel;
using detail::TileArgs;

constexpr int64_t kBq = 2 * kPanel;  // queries per block: two B panels
constexpr int64_t kBkTarget = 128;   // keys per block, rounded to a multiple of mr

int64_t div_up(int64_t a, int64_t b) { return (a + b - 1) / b; }

void check_args(const char* fn, int64_t nq, int64_t nk, int heads, int head_dim,
                int64_t ldq, int64_t ldk, int64_t ldv) {
    const int64_t width = int64_t(heads) * head_dim;
    NEMO_CHECK(nq >= 0 && nk >= 1 && heads >= 1 && head_dim >= 1, fn, ": bad sizes nq=", nq,
               " nk=", nk, " heads=", heads, " head_dim=", head_dim);
    NEMO_CHECK(ldq >= width && ldk >= width && ldv >= width, fn, ": row strides (", ldq, ", ",
               ldk, ", ", ldv, ") smaller than heads*head_dim=", width);
}

}  // namespace

void attention(const float* q, int64_t ldq, const float* k, int64_t ldk, const float* v,
               int64_t ldv, int64_t nq, int64_t nk, int heads, int head_dim, float scale,
               float* o, int64_t ldo, float* lse) {
    check_args("attention", nq, nk, heads, head_dim, ldq, ldk, ldv);
    NEMO_CHECK(ldo >= int64_t(heads) * head_dim, "attention: ldo ", ldo, " too small");
    if (nq == 0) return;
    const IsaKernels& K = detail::active_kernels();
    const int mr = K.mr;
    const int64_t d = head_dim;
    const int64_t bk = div_up(kBkTarget, mr) * mr;

    const int64_t q_blocks = div_up(nq, kBq);
    const float qscale = scale * detail::kLog2e;
#pragma omp parallel
    {
        const int64_t qpan = div_up(kBq, kPanel);
        float* qpack = detail::scratch(detail::Scratch::attn_tile,
                                       size_t(qpan * d * kPanel + bk * kBq + kBq * d + 3 * kBq));
        float* s = qpack + qpan * d * kPanel;
        float* acc = s + bk * kBq;
        float* m = acc + kBq * d;
        float* l = m + kBq;
        float* corr = l + kBq;
#pragma omp for collapse(2) schedule(dynamic, 1)
        for (int h = 0; h < heads; ++h)
            for (int64_t qb = 0; qb < q_blocks; ++qb) {
                const int64_t q0 = qb * kBq, bq = std::min(kBq, nq - q0);
                detail::pack_b(q + q0 * ldq + h * d, 1, ldq, d, bq, qscale, qpack);
                std::fill_n(m, kBq, -std::numeric_limits<float>::infinity());
                std::fill_n(l, kBq, 0.0f);
                const float* kh = k + h * d;
                const float* vh = v + h * d;
                for (int64_t k0 = 0; k0 < nk; k0 += bk) {
                    const int64_t keys = std::min(bk, nk - k0);
                    TileArgs t;  // S^T = K_blk Q_blk^T, K rows read in place
                    t.kc = d;
                    t.a_stride = 1;
                    t.a_rstride = ldk;
                    t.ldc = kBq;
                    for (int64_t r0 = 0; r0 < keys; r0 += mr) {
                        t.a = kh + (k0 + r0) * ldk;
                        t.m = int(std::min<int64_t>(mr, keys - r0));
                        for (int64_t j0 = 0; j0 < bq; j0 += kPanel) {
                            t.b = qpack + j0 / kPanel * d * kPanel;
                            t.c = s + r0 * kBq + j0;
                            t.n = int(std::min<int64_t>(kPanel, bq - j0));
                            K.tile(t);
                        }
                    }
                    K.softmax_cols(s, kBq, int(keys), int(bq), m, l, corr);
                    TileArgs u;  // O = O * corr + P V_blk, P = (S^T)^T and V read in place
                    u.kc = keys;
                    u.a_stride = kBq;
                    u.b_stride = ldv;
                    u.ldc = d;
                    u.accumulate = k0 > 0;
                    for (int64_t i0 = 0; i0 < bq; i0 += mr) {
                        u.a = s + i0;
                        u.m = int(std::min<int64_t>(mr, bq - i0));
                        u.row_scale = corr + i0;
                        for (int64_t c0 = 0; c0 < d; c0 += kPanel) {
                            u.b = vh + k0 * ldv + c0;
                            u.c = acc + i0 * d + c0;
                            u.n = int(std::min<int64_t>(kPanel, d - c0));
                            K.tile(u);
                        }
                    }
                }
                for (int64_t i = 0; i < bq; ++i) {
                    const float inv = 1.0f / l[i];
                    float* dst = o + (q0 + i) * ldo + h * d;
                    for (int64_t c = 0; c < d; ++c) dst[c] = acc[i * d + c] * inv;
                    if (lse)
                        lse[h * nq + q0 + i] =
                            (m[i] + std::log2(l[i])) * 0.69314718055994531f;
                }
            }
    }
}

// For one head, with P = exp(scale Q K^T - lse) recomputed per tile:
//   D = rowsum(dO * O);  dV = P^T dO;  dP = dO V^T;  dS = P * (dP - D);
//   dQ = scale dS K;  dK = scale dS^T Q.
void attention_backward(const float* q, int64_t ldq, const float* k, int64_t ldk,
                        const float* v, int64_t ldv, const float* o, int64_t ldo,
                        const float* lse, const float* d_o, int64_t ld_do, int64_t nq,
                        int64_t nk, int heads, int head_dim, float scale, float* dq,
                        int64_t ld_dq, float* dk, int64_t ld_dk, float* dv, int64_t ld_dv) {
    check_args("attention_backward", nq, nk, heads, head_dim, ldq, ldk, ldv);
    NEMO_CHECK(lse && dq, "attention_backward: lse and dq are required");
    const int64_t d = head_dim;
    constexpr int64_t kBkBack = 256;
    auto zero_cols = [d](float* x, int64_t ld, int64_t rows, int h) {
        if (x)
            for (int64_t i = 0; i < rows; ++i) std::fill_n(x + i * ld + h * d, d, 0.0f);
    };
    // Heads in parallel; the products inside then run on one thread each.
#pragma omp parallel for schedule(dynamic, 1) if (heads > 1)
    for (int h = 0; h < heads; ++h) {
        zero_cols(dq, ld_dq, nq, h);
        zero_cols(dk, ld_dk, nk, h);
        zero_cols(dv, ld_dv, nk, h);
        std::vector<float> dsum(size_t(std::max<int64_t>(nq, 1)));
        for (int64_t i = 0; i < nq; ++i) {
            double acc = 0;
            for (int64_t c = 0; c < d; ++c)
                acc += double(d_o[i * ld_do + h * d + c]) * o[i * ldo + h * d + c];
            dsum[size_t(i)] = float(acc);
        }
        std::vector<float> p(size_t(kBq * kBkBack)), dp(size_t(kBq * kBkBack));
        const float* qh = q + h * d;
        const float* kh = k + h * d;
        const float* vh = v + h * d;
        const float* doh = d_o + h * d;
        for (int64_t q0 = 0; q0 < nq; q0 += kBq) {
            const int64_t bq = std::min(kBq, nq - q0);
            for (int64_t k0 = 0; k0 < nk; k0 += kBkBack) {
                const int64_t bk = std::min(kBkBack, nk - k0);
                gemm(false, true, bq, bk, d, scale, qh + q0 * ldq, ldq, kh + k0 * ldk, ldk, 0.0f,
                     p.data(), bk);
                for (int64_t i = 0; i < bq; ++i) {
                    const float li = lse[h * nq + q0 + i];
                    for (int64_t j = 0; j < bk; ++j) p[i * bk + j] = std::exp(p[i * bk + j] - li);
                }
                if (dv)
                    gemm(true, false, bk, d, bq, 1.0f, p.data(), bk, doh + q0 * ld_do, ld_do,
                         1.0f, dv + k0 * ld_dv + h * d, ld_dv);
                gemm(false, true, bq, bk, d, 1.0f, doh + q0 * ld_do, ld_do, vh + k0 * ldv, ldv,
                     0.0f, dp.data(), bk);
                for (int64_t i = 0; i < bq; ++i)
                    for (int64_t j = 0; j < bk; ++j)
                        dp[i * bk + j] = p[i * bk + j] * (dp[i * bk + j] - dsum[q0 + i]);
                gemm(false, false, bq, d, bk, scale, dp.data(), bk, kh + k0 * ldk, ldk, 1.0f,
                     dq + q0 * ld_dq + h * d, ld_dq);
                if (dk)
                    gemm(true, false, bk, d, bq, scale, dp.data(), bk, qh + q0 * ldq, ldq, 1.0f,
                         dk + k0 * ld_dk + h * d, ld_dk);
            }
        }
    }
}

}  // namespace nemo::kernels
