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
    // R R^T = I and det R = +1, to float precision.
    double worst = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            double s = 0;
            for (int k = 0; k < 3; ++k) s += double(R[i * 3 + k]) * R[j * 3 + k];
            worst = std::max(worst, std::abs(s - (i == j ? 1.0 : 0.0)));
        }
    const double det = double(R[0]) * (R[4] * R[8] - R[5] * R[7]) -
                       double(R[1]) * (R[3] * R[8] - R[5] * R[6]) +
                       double(R[2]) * (R[3] * R[7] - R[4] * R[6]);
    NEMO_CHECK(worst < 1e-4 && det > 0, "NeMO transform: the 3x3 matrix is not a rotation (|R R^T - I| = ",
               worst, ", det = ", det, ")");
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
    return o;
}

}  // namespace nemo::nets
