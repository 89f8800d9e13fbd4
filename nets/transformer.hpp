#pragma once
// The four transformer layer kinds of reference-model.md section 5 (torch
// nn.MultiheadAttention / TransformerEncoderLayer / TransformerDecoderLayer semantics),
// post-norm or pre-norm, 8 heads, FFN linear2(gelu(linear1(x))), LayerNorm eps 1e-5.
//
// Tokens are row-major matrices [rows, d]. A "batch" is `batch` consecutive row blocks of
// equal size: linear layers see all rows in one GEMM, attention runs per block (self) or
// per (block, memory) pair (cross). Cross-attention memories are projected to K/V once
// (project_memory) and reused for every query that attends to them.
//
// Each layer has forward() for inference and forward(x, saved) / backward(saved, dy) for
// the vector-Jacobian product w.r.t. the token input x (memories are constants), used by
// the encoder's UDF gradient. The VJP form runs one block (batch 1).
#include <cstdint>
#include <span>
#include <string>

#include "core/tensor.hpp"
#include "kernels/attention.hpp"
#include "nets/layers.hpp"
#include "weights/loader.hpp"

namespace nemo::nets {

inline constexpr int kTransformerHeads = 8;        // fixed by the reference
inline constexpr float kTransformerNormEps = 1e-5f;

// torch.nn.MultiheadAttention, batch_first, no masks: `<prefix>.in_proj_weight` [3d, d]
// (rows Wq; Wk; Wv), `.in_proj_bias` [3d], `.out_proj.{weight,bias}`.
struct MultiheadAttention {
    Linear q_proj;   // rows [0, d) of in_proj
    Linear kv_proj;  // rows [d, 3d): K then V
    Linear out_proj;
    int64_t d = 0;
    int heads = kTransformerHeads;

    // K/V of a memory, [nk, 2d]: K in columns [0, d), V in [d, 2d).
    // A cross-attention memory's K/V, projected once and read by every call: [nk, 2d]
    // floats, or, under bf16 precision on a CPU with bf16 dot products, bf16 panels
    // (kernels::PackedKV) instead, rounded once rather than in every call.
    struct Memory {
        Tensor kv;
        kernels::PackedKV kv16;
        int64_t rows() const { return kv.defined() ? kv.size(0) : kv16.keys(); }
    };

    static MultiheadAttention load(weights::Loader& loader, const std::string& prefix,
                                   int64_t d, bool vjp);
    // m [nk, d] -> its K/V.
    Memory project_memory(const Tensor& m) const;
    float scale() const;
    // Of the attention products: that of the projections (f32 where a VJP is needed).
    kernels::Precision precision() const { return q_proj.packed.precision(); }
};

// What a layer's VJP needs from its forward.
struct NormSaved {
    Tensor x, mean, rstd;  // LayerNorm input [n, d] and per-row statistics [n]
};
struct AttentionSaved {
    Tensor qkv;  // self-attention: [n, 3d] (Q, K, V); cross-attention: Q only [n, d]
    Tensor o;    // attention output before out_proj [n, d]
    Tensor lse;  // [heads, n]
};

// Self layer (TransformerEncoderLayer): keys self_attn, linear1, linear2, norm1, norm2.
struct SelfLayer {
    MultiheadAttention self_attn;
    Linear linear1, linear2;
    LayerNorm norm1, norm2;
    bool norm_first = false;

    struct Saved {
        NormSaved n1, n2;
        AttentionSaved sa;
        Tensor ff_pre;  // linear1 output before GELU [n, ffn]
    };

    // d and the FFN width come from the tensors' shapes. vjp=true keeps what backward needs.
    static SelfLayer load(weights::Loader& loader, const std::string& prefix, bool norm_first,
                          bool vjp = false);
    // x [batch * n, d]; self-attention within each of the `batch` row blocks.
    Tensor forward(const Tensor& x, int64_t batch = 1) const;
    Tensor forward(const Tensor& x, Saved& saved) const;
    // dx for dy = d(out); includes the coupling of all rows through K/V.
    Tensor backward(const Saved& saved, const Tensor& dy) const;
};

// Cross layer: keys multihead_attn, linear1, linear2, norm2, norm3.
struct CrossLayer {
    MultiheadAttention multihead_attn;
    Linear linear1, linear2;
    LayerNorm norm2, norm3;
    bool norm_first = false;

    struct Saved {
        NormSaved n2, n3;
        AttentionSaved ca;
        Tensor ff_pre;
    };

    static CrossLayer load(weights::Loader& loader, const std::string& prefix, bool norm_first,
                           bool vjp = false);
    // The memory is used as given (not normalized, also in pre-norm layers).
    MultiheadAttention::Memory project_memory(const Tensor& m) const {
        return multihead_attn.project_memory(m);
    }
    // x [B * n, d]; block b attends to *memories[b] (or all to memories[0] when size 1).
    Tensor forward(const Tensor& x,
                   std::span<const MultiheadAttention::Memory* const> memories) const;
    Tensor forward(const Tensor& x, const MultiheadAttention::Memory& memory) const;
    Tensor forward(const Tensor& x, const MultiheadAttention::Memory& memory,
                   Saved& saved) const;
    Tensor backward(const Saved& saved, const MultiheadAttention::Memory& memory,
                    const Tensor& dy) const;
};

// Decoder layer (TransformerDecoderLayer): keys self_attn, multihead_attn, linear1,
// linear2, norm1, norm2, norm3.
struct DecoderLayer {
    MultiheadAttention self_attn, multihead_attn;
    Linear linear1, linear2;
    LayerNorm norm1, norm2, norm3;
    bool norm_first = false;

    struct Saved {
        NormSaved n1, n2, n3;
        AttentionSaved sa, ca;
        Tensor ff_pre;
    };

    static DecoderLayer load(weights::Loader& loader, const std::string& prefix,
                             bool norm_first, bool vjp = false);
    MultiheadAttention::Memory project_memory(const Tensor& m) const {
        return multihead_attn.project_memory(m);
    }
    // x [B * n, d]; self-attention per block, block b cross-attends to *memories[b]
    // (or all to memories[0] when size 1).
    Tensor forward(const Tensor& x,
                   std::span<const MultiheadAttention::Memory* const> memories) const;
    Tensor forward(const Tensor& x, const MultiheadAttention::Memory& memory) const;
    Tensor forward(const Tensor& x, const MultiheadAttention::Memory& memory,
                   Saved& saved) const;
    Tensor backward(const Saved& saved, const MultiheadAttention::Memory& memory,
                    const Tensor& dy) const;
};

}  // namespace nemo::nets
