#pragma once
// The NeMO encoder after the backbone (reference-model.md section 6, steps 2-8):
// cross-view encoder, point encoder, lifting, UDF, and the UDF gradient w.r.t. the
// sample points by analytic reverse-mode passes (each layer's VJP next to its forward).
//
//   tokens [t, g*g, d] --cross_view--> memory [t*g*g, d]
//   q [n,3] --point_encoder--> [n,d] --lifting(memory)--> features_3d [n,d]
//   --udf--> distances = 2 (1 + tanh x) [n,1];  G = d(sum distances)/dq  [n,3]
//   surface = q - distance * G/max(|G|,1e-12);  features_3d_updated = features_3d + PE(surface)
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "core/tensor.hpp"
#include "nets/field.hpp"
#include "nets/transformer.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

namespace nemo::nets {

// Every tensor the encoder produces for one object.
struct EncoderOutput {
    Tensor sample_points;        // q [n,3]
    Tensor features_3d;          // [n,d]
    Tensor distances;            // [n,1]
    Tensor gradients_raw;        // G [n,3], before normalization
    Tensor gradients;            // G/max(|G|,1e-12) [n,3]
    Tensor surface_points;       // [n,3]
    Tensor features_3d_updated;  // [n,d]
};

// Called with (stage name, tensor) after each stage, for golden tests and debugging. Names
// match tests/golden/README.md: "cross_view.output", "point_encoder.output",
// "lifting.decoder_layer.<i>", "lifting.cross_attention_layer.<i>",
// "lifting.self_attention_layer.<i>".
using StageObserver = std::function<void(const std::string& stage, const Tensor& value)>;

struct Encoder {
    // nemo.cross_view_encoder.transformers_cross.<i> / .transformers_self.<i>
    std::vector<CrossLayer> cross_view_cross;
    std::vector<SelfLayer> cross_view_self;
    Field point_encoder;  // point_encoder.skip_mlp (shared with the decoder side)
    // nemo.lifting.decoder_layer.<i>, .cross_attention_layer.<i>, .self_attention_layer.<i>
    std::vector<DecoderLayer> lifting_decoder;
    std::vector<CrossLayer> lifting_cross;
    std::vector<SelfLayer> lifting_self;
    Field udf;  // nemo.nudf.skip_mlp
    int64_t d = 0;

    // Layer counts come from the tensor names and are checked against the config; widths
    // come from the shapes. Marks the stored-but-unused encoder tensors as ignored.
    static Encoder load(weights::Loader& loader, const weights::ModelConfig& config);

    // tokens [t, g*g, d] (after backbone_out), view 0 the anchor -> [t*g*g, d], view-major.
    Tensor cross_view(const Tensor& tokens, const StageObserver& observe = {}) const;
    // q [n,3] -> point features [n,d].
    Tensor encode_points(const Tensor& q) const { return point_encoder.forward(q); }
    // From the cross-view output and the sample points: lifting, UDF, gradient, surface
    // points and features_3d_updated.
    EncoderOutput lift(const Tensor& memory, const Tensor& sample_points,
                       const StageObserver& observe = {}) const;
    // features_3d + point_encoder(surface_points), both [n, ...].
    Tensor update_features(const Tensor& features_3d, const Tensor& surface_points) const;
    // cross_view then lift.
    EncoderOutput encode(const Tensor& tokens, const Tensor& sample_points,
                         const StageObserver& observe = {}) const;
};

// n points uniform in [-1,1]^3 from a seeded generator (std::mt19937_64, so the same seed
// gives the same points on every platform).
Tensor random_sample_points(int64_t n, uint64_t seed);

}  // namespace nemo::nets
