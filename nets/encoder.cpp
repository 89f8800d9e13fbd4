#include "nets/encoder.hpp"

#include <algorithm>
#include <cmath>
#include <random>

#include "core/error.hpp"
#include "kernels/activations.hpp"

namespace nemo::nets {

using Memory = MultiheadAttention::Memory;

namespace {

int count_checked(weights::Loader& loader, const std::string& prefix, int expected,
                  const char* config_field) {
    const int n = loader.count_indexed(prefix + ".");
    NEMO_CHECK(n == expected, loader.file().path(), ": ", n, " layers ", prefix,
               ".<i> but the config says ", config_field, " = ", expected);
    return n;
}

void check_width(int64_t got, int64_t d, const std::string& what) {
    NEMO_CHECK(got == d, what, " has width ", got, " but the point features have width ", d);
}

}  // namespace

Encoder Encoder::load(weights::Loader& loader, const weights::ModelConfig& cfg) {
    Encoder e;
    const bool nf = cfg.norm_first;
    e.point_encoder = Field::load(loader, "point_encoder", cfg.pos_enc_length, true);
    e.d = e.point_encoder.out_dim();

    const std::string cv = "nemo.cross_view_encoder.";
    const int ncv = count_checked(loader, cv + "transformers_cross", cfg.encoder_layers,
                                  "encoder_layers");
    count_checked(loader, cv + "transformers_self", cfg.encoder_layers, "encoder_layers");
    for (int i = 0; i < ncv; ++i) {
        const std::string s = std::to_string(i);
        e.cross_view_cross.push_back(CrossLayer::load(loader, cv + "transformers_cross." + s, nf));
        e.cross_view_self.push_back(SelfLayer::load(loader, cv + "transformers_self." + s, nf));
        check_width(e.cross_view_cross.back().multihead_attn.d, e.d, cv + "transformers_cross." + s);
        check_width(e.cross_view_self.back().self_attn.d, e.d, cv + "transformers_self." + s);
    }

    const std::string lf = "nemo.lifting.";
    const int ndec = count_checked(loader, lf + "decoder_layer", cfg.lifting_decoder_layers,
                                   "lifting_decoder_layers");
    const int ncross = count_checked(loader, lf + "cross_attention_layer",
                                     cfg.lifting_cross_attention_layers,
                                     "lifting_cross_attention_layers");
    const int nself = count_checked(loader, lf + "self_attention_layer",
                                    cfg.lifting_self_attention_layers,
                                    "lifting_self_attention_layers");
    for (int i = 0; i < ndec; ++i) {
        const std::string p = lf + "decoder_layer." + std::to_string(i);
        e.lifting_decoder.push_back(DecoderLayer::load(loader, p, nf, true));
        check_width(e.lifting_decoder.back().self_attn.d, e.d, p);
    }
    for (int i = 0; i < ncross; ++i) {
        const std::string p = lf + "cross_attention_layer." + std::to_string(i);
        e.lifting_cross.push_back(CrossLayer::load(loader, p, nf, true));
        check_width(e.lifting_cross.back().multihead_attn.d, e.d, p);
    }
    for (int i = 0; i < nself; ++i) {
        const std::string p = lf + "self_attention_layer." + std::to_string(i);
        e.lifting_self.push_back(SelfLayer::load(loader, p, nf, true));
        check_width(e.lifting_self.back().self_attn.d, e.d, p);
    }

    e.udf = Field::load(loader, "nemo.nudf", 0, true);
    check_width(e.udf.in_dim(), e.d, "nemo.nudf.skip_mlp.input_layer");
    NEMO_CHECK(e.udf.out_dim() == 1, loader.file().path(),
               ": nemo.nudf.skip_mlp.output_layer must give 1 value, gives ", e.udf.out_dim());

    // Stored but unused at inference: the point encoder's second copy and the training-only
    // embeddings of the cross-view encoder (reference-model.md section 1).
    for (const std::string& name : loader.names())
        if (name.rfind("nemo.point_encoder.", 0) == 0) loader.ignore(name);
    loader.ignore(cv + "pixel_emb");
    loader.ignore(cv + "cam_emb");
    return e;
}

Tensor Encoder::cross_view(const Tensor& tokens, const StageObserver& observe) const {
    NEMO_CHECK(tokens.dim() == 3 && tokens.size(2) == d && tokens.size(0) >= 1,
               "cross-view encoder: tokens must be [t, g*g, ", d, "], got ", tokens.shape_str());
    const int64_t t = tokens.size(0), gg = tokens.size(1);
    Tensor x = tokens.reshape({t * gg, d});
    // Per layer: O = cross(O, memory = A); [A; O] = self([A; O]). With t = 1, O is empty.
    for (size_t i = 0; i < cross_view_cross.size(); ++i) {
        if (t > 1) {
            const Tensor anchor = x.slice(0, gg);
            const Memory mem = cross_view_cross[i].project_memory(anchor);
            const Tensor others = cross_view_cross[i].forward(x.slice(gg, t * gg), mem);
            const Tensor parts[] = {anchor, others};
            x = cat0(parts);
        }
        x = cross_view_self[i].forward(x);
    }
    if (observe) observe("cross_view.output", x);
    return x;
}

Tensor Encoder::update_features(const Tensor& features_3d, const Tensor& surface_points) const {
    const int64_t n = rows_of(surface_points, 3, "surface_points");
    NEMO_CHECK(features_3d.dim() == 2 && features_3d.size(0) == n && features_3d.size(1) == d,
               "features_3d must be [", n, ", ", d, "], got ", features_3d.shape_str());
    Tensor out = point_encoder.forward(surface_points);
    float* o = out.data();
    const float* f = features_3d.data();
    for (int64_t i = 0; i < n * d; ++i) o[i] += f[i];
    return out;
}

EncoderOutput Encoder::lift(const Tensor& memory, const Tensor& q,
                            const StageObserver& observe) const {
    const int64_t n = rows_of(q, 3, "sample_points");
    NEMO_CHECK(q.dim() == 2 && n >= 1, "sample_points must be [n, 3] with n >= 1, got ",
               q.shape_str());
    rows_of(memory, d, "lifting memory (template tokens)");
    const Tensor mem2d = memory.reshape({-1, d});

    // ---- forward, keeping what the VJPs need --------------------------------------------
    Field::Saved pe_saved;
    Tensor x = point_encoder.forward(q, pe_saved);
    if (observe) observe("point_encoder.output", x);

    // The template tokens are constants: their K/V are projected once per layer and reused
    // by the backward pass.
    std::vector<Memory> dec_mem, cross_mem;
    std::vector<DecoderLayer::Saved> dec_saved(lifting_decoder.size());
    std::vector<CrossLayer::Saved> cross_saved(lifting_cross.size());
    std::vector<SelfLayer::Saved> self_saved(lifting_self.size());
    for (size_t i = 0; i < lifting_decoder.size(); ++i) {
        dec_mem.push_back(lifting_decoder[i].project_memory(mem2d));
        x = lifting_decoder[i].forward(x, dec_mem[i], dec_saved[i]);
        if (observe) observe("lifting.decoder_layer." + std::to_string(i), x);
    }
    for (size_t i = 0; i < lifting_cross.size(); ++i) {
        cross_mem.push_back(lifting_cross[i].project_memory(mem2d));
        x = lifting_cross[i].forward(x, cross_mem[i], cross_saved[i]);
        if (observe) observe("lifting.cross_attention_layer." + std::to_string(i), x);
    }
    for (size_t i = 0; i < lifting_self.size(); ++i) {
        x = lifting_self[i].forward(x, self_saved[i]);
        if (observe) observe("lifting.self_attention_layer." + std::to_string(i), x);
    }
    EncoderOutput out;
    out.sample_points = q;
    out.features_3d = x;

    Field::Saved udf_saved;
    const Tensor raw = udf.forward(x, udf_saved);  // [n,1]
    Tensor th = Tensor::empty({n, 1});
    kernels::tanh(raw.data(), th.data(), n);
    out.distances = Tensor::empty({n, 1});
    for (int64_t i = 0; i < n; ++i) out.distances.data()[i] = 2.0f * (1.0f + th.data()[i]);

    // ---- backward with cotangent ones on the distances ----------------------------------
    // In the forward pass this was: dist = 2 (1 + tanh(raw)); so now d(raw) = 2 tanh'(raw).
    Tensor draw = Tensor::empty({n, 1});
    std::fill_n(draw.data(), n, 2.0f);
    kernels::tanh_backward(th.data(), draw.data(), draw.data(), n);
    Tensor dx = udf.backward(udf_saved, draw);
    udf_saved = {};
    // Each layer's activations are released as soon as its VJP has run.
    for (size_t i = lifting_self.size(); i-- > 0;) {
        dx = lifting_self[i].backward(self_saved[i], dx);
        self_saved[i] = {};
    }
    for (size_t i = lifting_cross.size(); i-- > 0;) {
        dx = lifting_cross[i].backward(cross_saved[i], cross_mem[i], dx);
        cross_saved[i] = {};
        cross_mem[i] = {};
    }
    for (size_t i = lifting_decoder.size(); i-- > 0;) {
        dx = lifting_decoder[i].backward(dec_saved[i], dec_mem[i], dx);
        dec_saved[i] = {};
        dec_mem[i] = {};
    }
    out.gradients_raw = point_encoder.backward(pe_saved, dx);

    // ---- normalize, surface points, updated features -------------------------------------
    out.gradients = Tensor::empty({n, 3});
    out.surface_points = Tensor::empty({n, 3});
    const float* g = out.gradients_raw.data();
    const float* qd = q.data();
    for (int64_t i = 0; i < n; ++i) {
        const float norm = std::sqrt(g[3 * i] * g[3 * i] + g[3 * i + 1] * g[3 * i + 1] +
                                     g[3 * i + 2] * g[3 * i + 2]);
        const float inv = 1.0f / std::max(norm, 1e-12f);
        for (int c = 0; c < 3; ++c) {
            const float gh = g[3 * i + c] * inv;
            out.gradients.data()[3 * i + c] = gh;
            out.surface_points.data()[3 * i + c] =
                qd[3 * i + c] - out.distances.data()[i] * gh;
        }
    }
    out.features_3d_updated = update_features(out.features_3d, out.surface_points);
    return out;
}

EncoderOutput Encoder::encode(const Tensor& tokens, const Tensor& sample_points,
                              const StageObserver& observe) const {
    return lift(cross_view(tokens, observe), sample_points, observe);
}

Tensor random_sample_points(int64_t n, uint64_t seed) {
    NEMO_CHECK(n >= 1, "number of sample points must be >= 1, got ", n);
    std::mt19937_64 rng(seed);
    Tensor q = Tensor::empty({n, 3});
    // 24 random bits per coordinate, mapped to [-1, 1): exact in float, platform independent.
    for (int64_t i = 0; i < 3 * n; ++i)
        q.data()[i] = float(int64_t(rng() >> 40)) * (2.0f / 16777216.0f) - 1.0f;
    return q;
}

}  // namespace nemo::nets
