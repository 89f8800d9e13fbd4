#pragma once
// The NeMO object (reference-model.md section 6.8) and its file format
// (/work/shared/docs/interfaces.md): a .safetensors file with tensors surface_points [n,3],
// features_3d [n,d], features_3d_updated [n,d], sample_points [n,3], distances [n,1],
// gradients [n,3] and metadata format = "nemo-object", version = "1", model_fingerprint,
// num_templates, image_size, and "mesh_to_nemo" when encoded from a CAD model.
#include <array>
#include <cstdint>
#include <optional>
#include <string>

#include "core/tensor.hpp"
#include "nets/encoder.hpp"
#include "weights/safetensors.hpp"

namespace nemo::nets {

inline constexpr const char* kNemoObjectFormat = "nemo-object";
inline constexpr const char* kNemoObjectVersion = "1";

// p -> scale * R p + t, R a rotation (row-major 3x3).
struct Similarity {
    std::array<float, 9> rotation{1, 0, 0, 0, 1, 0, 0, 0, 1};
    std::array<float, 3> translation{0, 0, 0};
    float scale = 1.0f;
};

// Throws nemo::Error "<what> is not a rotation (...)" unless |R R^T - I| < 1e-4 and det R > 0
// (R row-major).
void check_rotation(const std::array<double, 9>& R, const std::string& what);

struct NemoObject {
    Tensor surface_points;       // [n,3]
    Tensor features_3d;          // [n,d]
    Tensor features_3d_updated;  // [n,d], what the decoder attends to
    Tensor sample_points;        // [n,3]
    Tensor distances;            // [n,1]
    Tensor gradients;            // [n,3], unit length
    std::string model_fingerprint;  // Model::identity() of the weights it was encoded with
    int num_templates = 0;
    int image_size = 0;
    // Encoded from CAD-model points: p_nemo = scale * R p_mesh + t, so poses can be given in
    // the mesh's frame. Metadata "mesh_to_nemo": {"scale": s, "R": [9, row-major], "t": [3]}.
    std::optional<Similarity> mesh_to_nemo;

    int64_t num_points() const { return surface_points.defined() ? surface_points.size(0) : 0; }
    int64_t dim() const { return features_3d.defined() ? features_3d.size(1) : 0; }

    // Throws nemo::Error naming `source` and the first missing or inconsistent tensor.
    void validate(const std::string& source) const;
    // Atomic write (temporary file + rename).
    void save(const std::string& path) const;
    // Reads and validates every tensor shape, the metadata and finiteness.
    static NemoObject load(const std::string& path);
    // The same from an already opened file; errors name `path`, which may be any label.
    static NemoObject read(const weights::SafeTensorsFile& file, const std::string& path);
};

// The encoder's result as an object (sample/surface points, features, ...).
NemoObject make_nemo_object(const EncoderOutput& out, std::string model_fingerprint,
                            int num_templates, int image_size);

// The union of two point sets of the same object and anchor: b's points after a's. Needs
// the same model fingerprint, width and image size and no conflicting mesh_to_nemo (one
// given is kept); the template counts add up.
NemoObject concatenate(const NemoObject& a, const NemoObject& b);

// Moves surface and sample points by T, rotates the gradients, scales the distances, keeps
// features_3d and recomputes features_3d_updated = features_3d + point_encoder(surface').
// mesh_to_nemo, if any, becomes T after it.
NemoObject transformed(const NemoObject& obj, const Similarity& T, const Encoder& encoder);

}  // namespace nemo::nets
