// Moving a NeMO by a similarity (nets/nemo_object.hpp: transformed). Kept apart from
// nemo_object.cpp, the file format, because it needs the encoder's point encoder; the
// NeMO-object fuzz target (tests/fuzz) links the reader alone.
#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "nets/nemo_object.hpp"

namespace nemo::nets {

NemoObject transformed(const NemoObject& obj, const Similarity& T, const Encoder& encoder) {
    obj.validate("(to transform)");
    const auto& R = T.rotation;
    std::array<double, 9> Rd;
    for (int i = 0; i < 9; ++i) Rd[size_t(i)] = R[size_t(i)];
    check_rotation(Rd, "NeMO transform: the 3x3 matrix");
    NEMO_CHECK(T.scale > 0 && std::isfinite(T.scale), "NeMO transform: scale must be positive, is ",
               T.scale);

    const int64_t n = obj.num_points();
    const auto move = [&](const Tensor& p, bool translate, float s) {
        Tensor out = Tensor::empty({n, 3});
        for (int64_t i = 0; i < n; ++i)
            for (int r = 0; r < 3; ++r) {
                const float* v = p.data() + 3 * i;
                float acc = R[r * 3] * v[0] + R[r * 3 + 1] * v[1] + R[r * 3 + 2] * v[2];
                out.data()[3 * i + r] = s * acc + (translate ? T.translation[r] : 0.0f);
            }
        return out;
    };
    NemoObject o = obj;
    o.surface_points = move(obj.surface_points, true, T.scale);
    o.sample_points = move(obj.sample_points, true, T.scale);
    o.gradients = move(obj.gradients, false, 1.0f);
    o.distances = obj.distances.clone();
    for (float& v : o.distances.values()) v *= T.scale;
    o.features_3d_updated = encoder.update_features(obj.features_3d, o.surface_points);
    if (obj.mesh_to_nemo) {  // p_nemo' = sT RT (s R p + t) + tT
        const Similarity& m = *obj.mesh_to_nemo;
        Similarity c;
        c.scale = T.scale * m.scale;
        for (int r = 0; r < 3; ++r) {
            float tr = 0;
            for (int k = 0; k < 3; ++k) {
                tr += R[r * 3 + k] * m.translation[k];
                float rr = 0;
                for (int q = 0; q < 3; ++q) rr += R[r * 3 + q] * m.rotation[q * 3 + k];
                c.rotation[r * 3 + k] = rr;
            }
            c.translation[r] = T.scale * tr + T.translation[r];
        }
        o.mesh_to_nemo = c;
    }
    return o;
}

}  // namespace nemo::nets
