#pragma once
// Multi-head scaled dot-product attention, non-causal, as torch.nn.MultiheadAttention
// computes it after the input projections. Token-major layout: row i of Q holds all heads,
// head h at columns [h*head_dim, (h+1)*head_dim). Matrices are views (kernels/types.hpp):
// Q/K/V can be column blocks of one packed projection output.
#include <cstdint>
#include <memory>

#include "kernels/gemm.hpp"

namespace nemo::kernels {

// O = softmax(scale * Q K^T) V per head, with online softmax over tiles of K/V (scores
// are never materialised beyond a tile). If lse != null it receives the per-row
// log-sum-exp of the scaled scores, [heads, nq], which attention_backward needs.
// Precision::bf16 (on CPUs with bf16 dot products, else f32): Q, K, the probabilities and
// V rounded to bf16 where they enter the two products; softmax and sums in float.
void attention(ConstMatView q, ConstMatView k, ConstMatView v, int64_t nq, int64_t nk,
               int heads, int head_dim, float scale, MatView o, float* lse = nullptr,
               Precision precision = Precision::f32);

// K and V rounded to bf16 once, in the panels attention's bf16 products read: for keys
// and values that many calls share (a NeMO's memory, projected once per NeMO and read by
// every decode), so that those calls skip the rounding. Holds the panels only.
class PackedKV {
public:
    PackedKV() = default;
    // K and V [nk, heads * head_dim]. Needs bf16_dot_available().
    static PackedKV pack(ConstMatView k, ConstMatView v, int64_t nk, int heads, int head_dim);
    int64_t keys() const { return nk_; }
    int heads() const { return heads_; }
    int head_dim() const { return int(d_); }
    bool empty() const { return !data_; }
    size_t bytes() const;
    const uint16_t* data() const { return data_.get(); }

private:
    int64_t nk_ = 0, d_ = 0;
    int heads_ = 0;
    std::shared_ptr<uint16_t[]> data_;
};

// attention() with Precision::bf16 on K/V packed once: the same numbers as with the K and V
// they were packed from, without rounding them again.
void attention(ConstMatView q, const PackedKV& kv, int64_t nq, float scale, MatView o,
               float* lse = nullptr);

// Vector-Jacobian product of attention(): given dO, writes dQ, and dK/dV when their data
// is non-null (overwritten, not accumulated). o and lse are the forward's outputs.
void attention_backward(ConstMatView q, ConstMatView k, ConstMatView v, ConstMatView o,
                        const float* lse, ConstMatView d_o, int64_t nq, int64_t nk, int heads,
                        int head_dim, float scale, MatView dq, MatView dk = {},
                        MatView dv = {});

}  // namespace nemo::kernels
