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
#include <memory>
#include <vector>

#include <omp.h>

#include "core/bf16.hpp"
#include "core/error.hpp"
#include "core/tensor.hpp"
#include "kernels/microkernels.hpp"
#include "kernels/scratch.hpp"

namespace nemo::kernels {
namespace {

using detail::IsaKernels;
using detail::TileArgs;

constexpr int64_t kBq = 2 * kPanel;  // queries per block: two B panels
constexpr int64_t kBkTarget = 128;   // keys per block, rounded to a multiple of mr
static_assert(kBkTarget >= kBq, "attention_backward keeps a dQ block in a key-block buffer");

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

namespace {

// O rows = acc / l; lse = (m + log2 l) ln 2 (base-2 running max and sum).
void finish_rows(const float* acc, const float* m, const float* l, int64_t rows, int64_t d,
                 float* o, int64_t ldo, float* lse) {
    for (int64_t i = 0; i < rows; ++i) {
        const float inv = 1.0f / l[i];
        for (int64_t c = 0; c < d; ++c) o[i * ldo + c] = acc[i * d + c] * inv;
        if (lse) lse[i] = (m[i] + std::log2(l[i])) * 0.69314718055994531f;
    }
}

// The bf16 panels of K and V, per (head, key block): K^T (d x keys), then V (keys x d).
struct KvLayout {
    int64_t bk, dp, kp, k_blocks, kblock, vblock;
    KvLayout(int64_t nk, int64_t d)
        : bk(kBkTarget), dp(detail::bf16_panel_k(d)), kp(detail::bf16_panel_k(kBkTarget)),
          k_blocks(div_up(nk, kBkTarget)), kblock(div_up(kBkTarget, kPanel) * dp * kPanel),
          vblock(div_up(d, kPanel) * kp * kPanel) {}
    int64_t halves(int heads) const { return heads * k_blocks * (kblock + vblock); }
};

void pack_kv(ConstMatView k, ConstMatView v, int64_t nk, int heads, int64_t d,
             const KvLayout& L, uint16_t* kv16) {
#pragma omp parallel for collapse(2) schedule(static)
    for (int h = 0; h < heads; ++h)
        for (int64_t kb = 0; kb < L.k_blocks; ++kb) {
            const int64_t k0 = kb * L.bk, keys = std::min(L.bk, nk - k0);
            uint16_t* dst = kv16 + (h * L.k_blocks + kb) * (L.kblock + L.vblock);
            // B(p, j) = K[j, p]
            detail::pack_b16(k.data + k0 * k.ld + h * d, 1, k.ld, d, keys, dst);
            detail::pack_b16(v.data + k0 * v.ld + h * d, v.ld, 1, keys, d, dst + L.kblock);
        }
}

// The forward with bf16 products (Precision::bf16 on a CPU with tile_bf16). Unlike the
// f32 forward, scores are computed with queries as rows, S = Q_blk K_blk^T, so that after
// the online softmax along the rows (softmax_rows) each query's probabilities are one
// contiguous row, rounded to bf16 by the vector kernel for P V (a transposed P would be
// rounded element by element). Q (scaled) is rounded per block of queries; K and V come
// rounded in the panels of pack_kv. Scores, softmax and the output accumulate in float.
void attention_bf16(ConstMatView q, const uint16_t* kv16, int64_t nq, int64_t nk, int heads,
                    int64_t d, float qscale, MatView o, float* lse) {
    const IsaKernels& K = detail::active_kernels();
    const int mr = K.mr;
    const KvLayout L(nk, d);
    const int64_t bk = L.bk, dp = L.dp, kp = L.kp, kblock = L.kblock;
    const int64_t q_blocks = div_up(nq, kBq), k_blocks = L.k_blocks;
    const int64_t vblock = L.vblock;
#pragma omp parallel
    {
        // Float scratch: scores [kBq, bk], output accumulator, m, l, corr, the scaled Q
        // block; then bf16 Q rows and P rows (two per float).
        const size_t floats = size_t(kBq * bk + kBq * d + 3 * kBq + kBq * d);
        const size_t halves = size_t(kBq * dp + kBq * kp);
        float* s = scratch(Scratch::attn_tile, floats + (halves + 1) / 2);
        float* acc = s + kBq * bk;
        float* m = acc + kBq * d;
        float* l = m + kBq;
        float* corr = l + kBq;
        float* qs = corr + kBq;
        auto* q16 = reinterpret_cast<uint16_t*>(qs + kBq * d);
        uint16_t* p16 = q16 + kBq * dp;
#pragma omp for collapse(2) schedule(dynamic, 1)
        for (int h = 0; h < heads; ++h)
            for (int64_t qb = 0; qb < q_blocks; ++qb) {
                const int64_t q0 = qb * kBq, bq = std::min(kBq, nq - q0);
                for (int64_t i = 0; i < bq; ++i) {
                    const float* qi = q.data + (q0 + i) * q.ld + h * d;
                    for (int64_t c = 0; c < d; ++c) qs[i * d + c] = qi[c] * qscale;
                    K.round_bf16(qs + i * d, q16 + i * dp, d);
                    if (dp > d) q16[i * dp + d] = 0;
                }
                std::fill_n(m, kBq, -std::numeric_limits<float>::infinity());
                std::fill_n(l, kBq, 0.0f);
                for (int64_t kb = 0; kb < k_blocks; ++kb) {
                    const int64_t k0 = kb * bk, keys = std::min(bk, nk - k0);
                    const int64_t keys_p = detail::bf16_panel_k(keys);
                    const uint16_t* kt = kv16 + (h * k_blocks + kb) * (kblock + vblock);
                    for (int64_t i0 = 0; i0 < bq; i0 += mr) {
                        TileArgs t;  // S = Q_blk K_blk^T
                        t.kc = d;
                        t.a16 = q16 + i0 * dp;
                        t.a16_rstride = dp;
                        t.ldc = bk;
                        t.m = int(std::min<int64_t>(mr, bq - i0));
                        for (int64_t j0 = 0; j0 < keys; j0 += kPanel) {
                            t.b16 = kt + j0 / kPanel * dp * kPanel;
                            t.c = s + i0 * bk + j0;
                            t.n = int(std::min<int64_t>(kPanel, keys - j0));
                            K.tile_bf16(t);
                        }
                    }
                    K.softmax_rows(s, bk, int(bq), int(keys), m, l, corr);
                    for (int64_t i = 0; i < bq; ++i) {
                        K.round_bf16(s + i * bk, p16 + i * kp, keys);
                        if (keys_p > keys) p16[i * kp + keys] = 0;
                    }
                    const uint16_t* vb = kt + kblock;
                    TileArgs u;  // O = O * corr + P V_blk
                    u.kc = keys;
                    u.a16_rstride = kp;
                    u.ldc = d;
                    u.accumulate = k0 > 0;
                    for (int64_t i0 = 0; i0 < bq; i0 += mr) {
                        u.a16 = p16 + i0 * kp;
                        u.m = int(std::min<int64_t>(mr, bq - i0));
                        u.row_scale = corr + i0;
                        for (int64_t c0 = 0; c0 < d; c0 += kPanel) {
                            u.b16 = vb + c0 / kPanel * keys_p * kPanel;
                            u.c = acc + i0 * d + c0;
                            u.n = int(std::min<int64_t>(kPanel, d - c0));
                            K.tile_bf16(u);
                        }
                    }
                }
                finish_rows(acc, m, l, bq, d, o.data + q0 * o.ld + h * d, o.ld,
                            lse ? lse + h * nq + q0 : nullptr);
            }
    }
}

}  // namespace

void attention(ConstMatView q, ConstMatView k, ConstMatView v, int64_t nq, int64_t nk,
               int heads, int head_dim, float scale, MatView o, float* lse, Precision precision) {
    check_args("attention", nq, nk, heads, head_dim, q.ld, k.ld, v.ld);
    NEMO_CHECK(o.ld >= int64_t(heads) * head_dim, "attention: o.ld ", o.ld, " too small");
    if (nq == 0) return;
    // Attention has no int8 form: under int8 it takes float_precision(int8).
    if (float_precision(precision) == Precision::bf16 && bf16_dot_available()) {
        // K and V rounded once per call, in the calling thread's scratch (read by all).
        const KvLayout L(nk, head_dim);
        auto* kv16 = reinterpret_cast<uint16_t*>(
            scratch(Scratch::attn_kv, size_t(div_up(L.halves(heads), 2))));
        pack_kv(k, v, nk, heads, head_dim, L, kv16);
        return attention_bf16(q, kv16, nq, nk, heads, head_dim, scale * detail::kLog2e, o, lse);
    }
    const IsaKernels& K = detail::active_kernels();
    const int mr = K.mr;
    const int64_t d = head_dim;
    const int64_t bk = div_up(kBkTarget, mr) * mr;

    const int64_t q_blocks = div_up(nq, kBq);
    const float qscale = scale * detail::kLog2e;
#pragma omp parallel
    {
        const int64_t qpan = div_up(kBq, kPanel);
        float* qpack = scratch(Scratch::attn_tile,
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
                detail::pack_b(q.data + q0 * q.ld + h * d, 1, q.ld, d, bq, qscale, qpack);
                std::fill_n(m, kBq, -std::numeric_limits<float>::infinity());
                std::fill_n(l, kBq, 0.0f);
                const float* kh = k.data + h * d;
                const float* vh = v.data + h * d;
                for (int64_t k0 = 0; k0 < nk; k0 += bk) {
                    const int64_t keys = std::min(bk, nk - k0);
                    TileArgs t;  // S^T = K_blk Q_blk^T, K rows read in place
                    t.kc = d;
                    t.a_stride = 1;
                    t.a_rstride = k.ld;
                    t.ldc = kBq;
                    for (int64_t r0 = 0; r0 < keys; r0 += mr) {
                        t.a = kh + (k0 + r0) * k.ld;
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
                    u.b_stride = v.ld;
                    u.ldc = d;
                    u.accumulate = k0 > 0;
                    for (int64_t i0 = 0; i0 < bq; i0 += mr) {
                        u.a = s + i0;
                        u.m = int(std::min<int64_t>(mr, bq - i0));
                        u.row_scale = corr + i0;
                        for (int64_t c0 = 0; c0 < d; c0 += kPanel) {
                            u.b = vh + k0 * v.ld + c0;
                            u.c = acc + i0 * d + c0;
                            u.n = int(std::min<int64_t>(kPanel, d - c0));
                            K.tile(u);
                        }
                    }
                }
                finish_rows(acc, m, l, bq, d, o.data + q0 * o.ld + h * d, o.ld,
                            lse ? lse + h * nq + q0 : nullptr);
            }
    }
}

PackedKV PackedKV::pack(ConstMatView k, ConstMatView v, int64_t nk, int heads, int head_dim) {
    check_args("PackedKV::pack", 1, nk, heads, head_dim, int64_t(heads) * head_dim, k.ld, v.ld);
    NEMO_CHECK(bf16_dot_available(), "PackedKV::pack: this CPU has no bf16 dot products");
    PackedKV p;
    p.nk_ = nk;
    p.heads_ = heads;
    p.d_ = head_dim;
    const KvLayout L(nk, head_dim);
    std::shared_ptr<float[]> f = allocate_floats(div_up(L.halves(heads), 2));
    p.data_ = std::shared_ptr<uint16_t[]>(f, reinterpret_cast<uint16_t*>(f.get()));
    pack_kv(k, v, nk, heads, head_dim, L, p.data_.get());
    return p;
}

size_t PackedKV::bytes() const {
    return empty() ? 0 : size_t(KvLayout(nk_, d_).halves(heads_)) * 2;
}

void attention(ConstMatView q, const PackedKV& kv, int64_t nq, float scale, MatView o,
               float* lse) {
    NEMO_CHECK(!kv.empty(), "attention: empty packed K/V");
    const int heads = kv.heads();
    const int64_t d = kv.head_dim();
    NEMO_CHECK(nq >= 0 && q.ld >= heads * d && o.ld >= heads * d, "attention: bad query shape [",
               nq, ", ", heads * d, "] (q.ld ", q.ld, ", o.ld ", o.ld, ")");
    if (nq == 0) return;
    attention_bf16(q, kv.data(), nq, kv.keys(), heads, d, scale * detail::kLog2e, o, lse);
}

// Backward, FlashAttention-2 style. With P = softmax(scale Q K^T) recomputed per block
// from Q, K and lse (never stored whole), per head:
//   D = rowsum(dO * O);  dV = P^T dO;  dP = dO V^T;  dS = scale P * (dP - D);
//   dQ = dS K;  dK = dS^T Q.
// Blocks are computed transposed, keys as rows: S^T = K (Q scale log2 e)^T exactly as
// in the forward, P^T = 2^(S^T - lse log2 e) (softmax_cols with the running max preset
// to the base-2 lse: as lse >= max score, the max stays lse up to rounding), and
// dP^T = V dO^T. Both S^T and dS^T then feed the products as row-major A operands in
// place, and as (dS^T)^T for dQ.
// Work items: with dK/dV, (head, key block), each owning its dK/dV rows, iterating over
// the query blocks; dQ is summed into per-thread buffers (static schedule, so the
// result does not depend on timing) and reduced at the end. dQ only: (head, query
// block), each owning its dQ rows. One parallel region for everything.
void attention_backward(ConstMatView q, ConstMatView k, ConstMatView v, ConstMatView o,
                        const float* lse, ConstMatView d_o, int64_t nq, int64_t nk, int heads,
                        int head_dim, float scale, MatView dq, MatView dk, MatView dv) {
    check_args("attention_backward", nq, nk, heads, head_dim, q.ld, k.ld, v.ld);
    NEMO_CHECK(nq == 0 || (lse && dq.data), "attention_backward: lse and dq are required");
    NEMO_CHECK(!dk.data == !dv.data, "attention_backward: dk and dv must be given together");
    const int64_t d = head_dim, width = int64_t(heads) * d;
    const bool kv = dk.data != nullptr;
    if (nq == 0) {  // no queries: dK = dV = 0
        for (int64_t j = 0; kv && j < nk; ++j) {
            std::fill_n(dk.data + j * dk.ld, width, 0.0f);
            std::fill_n(dv.data + j * dv.ld, width, 0.0f);
        }
        return;
    }
    const IsaKernels& K = detail::active_kernels();
    const int mr = K.mr;
    const int64_t bk = div_up(kBkTarget, mr) * mr;
    const int64_t q_blocks = div_up(nq, kBq), k_blocks = div_up(nk, bk);
    const int64_t panel_floats = d * kBq;  // one query block of Q^T or dO^T, packed
    // Shared, filled in the first phase: per head and query block the packed
    // (scale log2 e) Q^T and dO^T, and per head and query D and lse log2 e.
    const size_t shared_floats = size_t(2 * heads * q_blocks * panel_floats + 2 * heads * nq);
    std::unique_ptr<float[]> shared(new float[shared_floats]);
    float* qT = shared.get();
    float* doT = qT + heads * q_blocks * panel_floats;
    float* dsum = doT + heads * q_blocks * panel_floats;
    float* lse2 = dsum + heads * nq;
    const float qscale = scale * detail::kLog2e;
    const int nthreads = omp_get_max_threads();
    std::vector<float*> dq_part(size_t(nthreads), nullptr);

#pragma omp parallel num_threads(nthreads)
    {
#pragma omp for collapse(2) schedule(static)
        for (int h = 0; h < heads; ++h)
            for (int64_t qb = 0; qb < q_blocks; ++qb) {
                const int64_t q0 = qb * kBq, bq = std::min(kBq, nq - q0);
                const int64_t at = (h * q_blocks + qb) * panel_floats;
                detail::pack_b(q.data + q0 * q.ld + h * d, 1, q.ld, d, bq, qscale, qT + at);
                detail::pack_b(d_o.data + q0 * d_o.ld + h * d, 1, d_o.ld, d, bq, 1.0f,
                               doT + at);
                for (int64_t i = q0; i < q0 + bq; ++i) {
                    float acc = 0;
                    for (int64_t c = 0; c < d; ++c)
                        acc += d_o.data[i * d_o.ld + h * d + c] * o.data[i * o.ld + h * d + c];
                    dsum[h * nq + i] = acc;
                    lse2[h * nq + i] = lse[h * nq + i] * detail::kLog2e;
                }
            }

        const int tid = omp_get_thread_num();
        const size_t tile_floats = size_t(2 * bk * kBq + 2 * bk * d + 3 * kBq);
        float* s = scratch(Scratch::attn_tile,
                                   tile_floats + (kv ? size_t(nq * width) : 0));
        float* ds = s + bk * kBq;      // dP^T, then dS^T
        float* acc_a = ds + bk * kBq;  // dV block (kv) or dQ block
        float* acc_b = acc_a + bk * d; // dK block (kv)
        float* m = acc_b + bk * d;
        float* l = m + kBq;
        float* corr = l + kBq;
        float* dq_mine = s + tile_floats;  // this thread's dQ sum (kv only)
        if (kv) {
            std::fill_n(dq_mine, nq * width, 0.0f);
            dq_part[size_t(tid)] = dq_mine;
        }

        // P^T and dS^T of key block k0 (keys rows) x query block q0 (bq queries) of head h.
        auto block = [&](int h, int64_t k0, int64_t keys, int64_t qb, int64_t bq) {
            const int64_t q0 = qb * kBq, at = (h * q_blocks + qb) * panel_floats;
            TileArgs t;  // S^T = K_blk Q_blk^T and dP^T = V_blk dO_blk^T, K/V read in place
            t.kc = d;
            t.a_stride = 1;
            t.ldc = kBq;
            for (int pass = 0; pass < 2; ++pass) {
                const float* a = pass ? v.data + h * d : k.data + h * d;
                t.a_rstride = pass ? v.ld : k.ld;
                float* c = pass ? ds : s;
                const float* b = (pass ? doT : qT) + at;
                for (int64_t r0 = 0; r0 < keys; r0 += mr) {
                    t.a = a + (k0 + r0) * t.a_rstride;
                    t.m = int(std::min<int64_t>(mr, keys - r0));
                    for (int64_t j0 = 0; j0 < bq; j0 += kPanel) {
                        t.b = b + j0 / kPanel * d * kPanel;
                        t.c = c + r0 * kBq + j0;
                        t.n = int(std::min<int64_t>(kPanel, bq - j0));
                        K.tile(t);
                    }
                }
            }
            std::copy_n(lse2 + h * nq + q0, bq, m);
            std::fill_n(l, bq, 0.0f);
            K.softmax_cols(s, kBq, int(keys), int(bq), m, l, corr);
            const float* dsh = dsum + h * nq + q0;
            for (int64_t r = 0; r < keys; ++r) {
                const float* pr = s + r * kBq;
                float* dr = ds + r * kBq;
                for (int64_t j = 0; j < bq; ++j) dr[j] = scale * pr[j] * (dr[j] - dsh[j]);
            }
        };
        // C[rows, d] (+)= A[rows, kc] B[kc, d] with A element (p, r) at
        // a[p * a_stride + r * a_rstride] and B rows read in place (row stride ldb).
        auto product = [&](const float* a, int64_t a_stride, int64_t a_rstride, int64_t rows,
                           int64_t kc, const float* b, int64_t ldb, float* c, int64_t ldc,
                           bool accumulate) {
            TileArgs u;
            u.kc = kc;
            u.a_stride = a_stride;
            u.a_rstride = a_rstride;
            u.b_stride = ldb;
            u.ldc = ldc;
            u.accumulate = accumulate;
            for (int64_t i0 = 0; i0 < rows; i0 += mr) {
                u.a = a + i0 * a_rstride;
                u.m = int(std::min<int64_t>(mr, rows - i0));
                for (int64_t c0 = 0; c0 < d; c0 += kPanel) {
                    u.b = b + c0;
                    u.c = c + i0 * ldc + c0;
                    u.n = int(std::min<int64_t>(kPanel, d - c0));
                    K.tile(u);
                }
            }
        };

        if (kv) {
#pragma omp for collapse(2) schedule(static)
            for (int h = 0; h < heads; ++h)
                for (int64_t kb = 0; kb < k_blocks; ++kb) {
                    const int64_t k0 = kb * bk, keys = std::min(bk, nk - k0);
                    for (int64_t qb = 0; qb < q_blocks; ++qb) {
                        const int64_t q0 = qb * kBq, bq = std::min(kBq, nq - q0);
                        block(h, k0, keys, qb, bq);
                        // dV += P^T dO, dK += dS^T Q, dQ += dS K (A = (dS^T)^T)
                        product(s, 1, kBq, keys, bq, d_o.data + q0 * d_o.ld + h * d, d_o.ld,
                                acc_a, d, qb > 0);
                        product(ds, 1, kBq, keys, bq, q.data + q0 * q.ld + h * d, q.ld, acc_b,
                                d, qb > 0);
                        product(ds, kBq, 1, bq, keys, k.data + k0 * k.ld + h * d, k.ld,
                                dq_mine + q0 * width + h * d, width, true);
                    }
                    for (int64_t r = 0; r < keys; ++r) {
                        std::copy_n(acc_a + r * d, d, dv.data + (k0 + r) * dv.ld + h * d);
                        std::copy_n(acc_b + r * d, d, dk.data + (k0 + r) * dk.ld + h * d);
                    }
                }
            // The implicit barrier above makes every thread's dQ sum complete.
#pragma omp for schedule(static)
            for (int64_t i = 0; i < nq; ++i) {
                float* dst = dq.data + i * dq.ld;
                std::copy_n(dq_part[0] + i * width, width, dst);
                for (int t = 1; t < nthreads; ++t) {
                    const float* src = dq_part[size_t(t)];
                    if (!src) continue;
                    for (int64_t c = 0; c < width; ++c) dst[c] += src[i * width + c];
                }
            }
        } else {
#pragma omp for collapse(2) schedule(dynamic, 1)
            for (int h = 0; h < heads; ++h)
                for (int64_t qb = 0; qb < q_blocks; ++qb) {
                    const int64_t q0 = qb * kBq, bq = std::min(kBq, nq - q0);
                    for (int64_t kb = 0; kb < k_blocks; ++kb) {
                        const int64_t k0 = kb * bk, keys = std::min(bk, nk - k0);
                        block(h, k0, keys, qb, bq);
                        product(ds, kBq, 1, bq, keys, k.data + k0 * k.ld + h * d, k.ld, acc_a,
                                d, kb > 0);
                    }
                    for (int64_t i = 0; i < bq; ++i)
                        std::copy_n(acc_a + i * d, d, dq.data + (q0 + i) * dq.ld + h * d);
                }
        }
    }
}

}  // namespace nemo::kernels
