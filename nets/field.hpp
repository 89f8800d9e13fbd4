#pragma once
// The neural fields of the encoder (reference-model.md section 6.4/6.6): an optional
// positional encoding of 3D points followed by a skip MLP. The point encoder maps points
// [n,3] to features [n,d]; the UDF maps features [n,d] to one raw value per point.
// Each forward has its vector-Jacobian product (w.r.t. the input) next to it.
#include <cstdint>
#include <string>
#include <vector>

#include "core/tensor.hpp"
#include "nets/layers.hpp"
#include "weights/loader.hpp"

namespace nemo::nets {

// NeRF-style encoding of xyz, length L (L % 6 == 0): per coordinate c, frequencies 2^k for
// k < L/6, giving [sin(c 2^k)..., cos(c 2^k)...]; the three blocks are concatenated x, y, z.
// No pi factor, raw xyz not included.
struct PositionalEncoding {
    int length = 0;

    // q [n, 3] -> out [n, length].
    void forward(const float* q, int64_t n, float* out) const;
    // dq [n, 3] (overwritten) = VJP of forward at q given d(out) [n, length].
    void backward(const float* q, int64_t n, const float* dout, float* dq) const;
};

// SkipMLP with GELU: x = gelu(input_layer(in)); r = x;
// for hidden layer j: x = gelu(LN_j(linear_j(x))); if j != 0 and j % 2 == 0: x += r
// (r fixed); out = output_layer(x). Keys: input_layer, hidden_layers.<j>.0 (Linear),
// hidden_layers.<j>.1 (LayerNorm, eps 1e-5), output_layer.
struct SkipMlp {
    Linear input_layer;
    std::vector<Linear> hidden;
    std::vector<LayerNorm> hidden_norms;
    Linear output_layer;

    struct Saved {
        Tensor input_pre;                 // input_layer output before GELU [n, w]
        std::vector<Tensor> pre, mean, rstd;  // per hidden layer: linear output (LN input), stats
    };

    // Widths and the hidden layer count come from the file. vjp=true keeps what backward needs.
    static SkipMlp load(weights::Loader& loader, const std::string& prefix, bool vjp = false);
    int64_t in_dim() const { return input_layer.in; }
    int64_t out_dim() const { return output_layer.out; }

    Tensor forward(const Tensor& x) const;  // [n, in] -> [n, out]
    Tensor forward(const Tensor& x, Saved& saved) const;
    Tensor backward(const Saved& saved, const Tensor& dy) const;  // d(in) [n, in]

private:
    Tensor run(const Tensor& x, Saved* saved) const;
};

// Positional encoding (if any) + skip MLP: `<prefix>.skip_mlp.*`.
struct Field {
    PositionalEncoding posenc;  // length 0: the MLP sees the input directly
    SkipMlp mlp;

    struct Saved {
        Tensor q;  // the field input (needed by the positional encoding's VJP)
        SkipMlp::Saved mlp;
    };

    // pos_enc_length 0 means none; otherwise the MLP input width must equal it.
    static Field load(weights::Loader& loader, const std::string& prefix, int pos_enc_length,
                      bool vjp = false);
    int64_t in_dim() const { return posenc.length ? 3 : mlp.in_dim(); }
    int64_t out_dim() const { return mlp.out_dim(); }

    Tensor forward(const Tensor& q) const;  // [n, in_dim] -> [n, out_dim]
    Tensor forward(const Tensor& q, Saved& saved) const;
    Tensor backward(const Saved& saved, const Tensor& dy) const;  // dq [n, in_dim]
};

}  // namespace nemo::nets
