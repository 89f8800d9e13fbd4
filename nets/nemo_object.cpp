#include "nets/nemo_object.hpp"

#include <cmath>
#include <nlohmann/json.hpp>

#include "core/error.hpp"
#include "weights/identity.hpp"
#include "weights/safetensors.hpp"

namespace nemo::nets {

namespace {

struct Field3 {
    const char* name;
    Tensor NemoObject::*member;
    int64_t cols;  // -1: the width d
};
constexpr Field3 kTensors[] = {
    {"surface_points", &NemoObject::surface_points, 3},
    {"features_3d", &NemoObject::features_3d, -1},
    {"features_3d_updated", &NemoObject::features_3d_updated, -1},
    {"sample_points", &NemoObject::sample_points, 3},
    {"distances", &NemoObject::distances, 1},
    {"gradients", &NemoObject::gradients, 3},
};

int parse_positive(const std::string& source, const char* key, const std::string& v) {
    size_t used = 0;
    long long x = -1;
    try {
        x = std::stoll(v, &used);
    } catch (const std::exception&) {
        used = 0;
    }
    NEMO_CHECK(used == v.size() && x >= 1 && x <= (1 << 30), "NeMO object ", source,
               ": metadata \"", key, "\" must be a positive integer, is \"", v, "\"");
    return int(x);
}

std::string mesh_to_nemo_json(const Similarity& m) {
    nlohmann::json j;
    j["scale"] = m.scale;
    j["R"] = m.rotation;
    j["t"] = m.translation;
    return j.dump();
}

Similarity parse_mesh_to_nemo(const std::string& source, const std::string& text) {
    const std::string what = "NeMO object " + source + ": metadata \"mesh_to_nemo\"";
    Similarity m;
    try {
        const auto j = nlohmann::json::parse(text);
        m.scale = j.at("scale").get<float>();
        m.rotation = j.at("R").get<std::array<float, 9>>();
        m.translation = j.at("t").get<std::array<float, 3>>();
    } catch (const nlohmann::json::exception&) {
        fail(what, " must be {\"scale\": s, \"R\": [9 numbers], \"t\": [3 numbers]}, is ", text);
    }
    NEMO_CHECK(std::isfinite(m.scale) && m.scale > 0, what, ": scale must be positive, is ", m.scale);
    for (float v : m.translation) NEMO_CHECK(std::isfinite(v), what, ": t is not finite");
    std::array<double, 9> R;
    for (int i = 0; i < 9; ++i) R[size_t(i)] = m.rotation[size_t(i)];
    check_rotation(R, what + ": R");
    return m;
}

}  // namespace

void check_rotation(const std::array<double, 9>& R, const std::string& what) {
    double worst = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            double s = 0;
            for (int k = 0; k < 3; ++k) s += R[size_t(i * 3 + k)] * R[size_t(j * 3 + k)];
            worst = std::max(worst, std::abs(s - (i == j ? 1.0 : 0.0)));
        }
    const double det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6]) +
                       R[2] * (R[3] * R[7] - R[4] * R[6]);
    NEMO_CHECK(worst < 1e-4 && det > 0, what, " is not a rotation (|R R^T - I| = ", worst,
               ", det = ", det, ")");
}

void NemoObject::validate(const std::string& source) const {
    NEMO_CHECK(surface_points.defined(), "NeMO object ", source, ": tensor surface_points is missing");
    const int64_t n = surface_points.size(0);
    NEMO_CHECK(features_3d.defined() && features_3d.dim() == 2, "NeMO object ", source,
               ": tensor features_3d must be [n, d], is ",
               features_3d.defined() ? features_3d.shape_str() : "missing");
    const int64_t d = features_3d.size(1);
    NEMO_CHECK(n >= 1 && d >= 1, "NeMO object ", source, ": holds no points");
    for (const Field3& f : kTensors) {
        const Tensor& t = this->*f.member;
        const int64_t cols = f.cols < 0 ? d : f.cols;
        NEMO_CHECK(t.defined(), "NeMO object ", source, ": tensor ", f.name, " is missing");
        NEMO_CHECK(t.dim() == 2 && t.size(0) == n && t.size(1) == cols, "NeMO object ", source,
                   ": tensor ", f.name, " has shape ", t.shape_str(), ", expected [", n, ", ",
                   cols, "] (n from surface_points, d from features_3d)");
        for (float v : t.values())
            NEMO_CHECK(std::isfinite(v), "NeMO object ", source, ": tensor ", f.name,
                       " holds a non-finite value");
    }
    NEMO_CHECK(num_templates >= 1, "NeMO object ", source, ": num_templates is ", num_templates);
    NEMO_CHECK(image_size >= 1, "NeMO object ", source, ": image_size is ", image_size);
}

void NemoObject::save(const std::string& path) const {
    validate(path);
    weights::SafeTensorsWriter w;
    for (const Field3& f : kTensors) w.add(f.name, this->*f.member);
    w.set_metadata("format", kNemoObjectFormat);
    w.set_metadata("version", kNemoObjectVersion);
    w.set_metadata("model_fingerprint", model_fingerprint);
    w.set_metadata("num_templates", std::to_string(num_templates));
    w.set_metadata("image_size", std::to_string(image_size));
    if (mesh_to_nemo) w.set_metadata("mesh_to_nemo", mesh_to_nemo_json(*mesh_to_nemo));
    w.write(path);
}

NemoObject NemoObject::load(const std::string& path) {
    return read(weights::SafeTensorsFile::open(path), path);
}

NemoObject NemoObject::read(const weights::SafeTensorsFile& file, const std::string& path) {
    const auto meta = [&](const char* key) {
        const auto v = file.metadata(key);
        NEMO_CHECK(v.has_value(), "NeMO object ", path, ": metadata \"", key, "\" is missing");
        return *v;
    };
    NEMO_CHECK(meta("format") == kNemoObjectFormat, "NeMO object ", path, ": format is \"",
               meta("format"), "\", expected \"", kNemoObjectFormat, "\"");
    NEMO_CHECK(meta("version") == kNemoObjectVersion, "NeMO object ", path,
               ": format version \"", meta("version"), "\" is not supported (this build reads ",
               kNemoObjectVersion, ")");
    NemoObject o;
    for (const Field3& f : kTensors) {
        NEMO_CHECK(file.contains(f.name), "NeMO object ", path, ": tensor ", f.name,
                   " is missing");
        o.*f.member = file.load(f.name);
    }
    o.model_fingerprint = meta("model_fingerprint");
    o.num_templates = parse_positive(path, "num_templates", meta("num_templates"));
    o.image_size = parse_positive(path, "image_size", meta("image_size"));
    if (auto m = file.metadata("mesh_to_nemo")) o.mesh_to_nemo = parse_mesh_to_nemo(path, *m);
    o.validate(path);
    return o;
}

NemoObject make_nemo_object(const EncoderOutput& out, std::string model_fingerprint,
                            int num_templates, int image_size) {
    NemoObject o;
    o.surface_points = out.surface_points;
    o.features_3d = out.features_3d;
    o.features_3d_updated = out.features_3d_updated;
    o.sample_points = out.sample_points;
    o.distances = out.distances;
    o.gradients = out.gradients;
    o.model_fingerprint = std::move(model_fingerprint);
    o.num_templates = num_templates;
    o.image_size = image_size;
    o.validate("(encoder output)");
    return o;
}

NemoObject concatenate(const NemoObject& a, const NemoObject& b) {
    a.validate("(first of the concatenation)");
    b.validate("(second of the concatenation)");
    NEMO_CHECK(a.model_fingerprint == b.model_fingerprint,
               "cannot concatenate NeMO objects encoded with different weights (",
               weights::describe_identity(a.model_fingerprint), " and ",
               weights::describe_identity(b.model_fingerprint), ")");
    NEMO_CHECK(a.dim() == b.dim(), "cannot concatenate NeMO objects of widths ", a.dim(), " and ",
               b.dim());
    NEMO_CHECK(a.image_size == b.image_size, "cannot concatenate NeMO objects of image sizes ",
               a.image_size, " and ", b.image_size);
    NemoObject o;
    for (const Field3& f : kTensors) {
        const Tensor parts[] = {a.*f.member, b.*f.member};
        o.*f.member = cat0(parts);
    }
    if (a.mesh_to_nemo && b.mesh_to_nemo)
        NEMO_CHECK(mesh_to_nemo_json(*a.mesh_to_nemo) == mesh_to_nemo_json(*b.mesh_to_nemo),
                   "cannot concatenate NeMO objects with different mesh_to_nemo (",
                   mesh_to_nemo_json(*a.mesh_to_nemo), " and ", mesh_to_nemo_json(*b.mesh_to_nemo),
                   "): not the same anchor frame");
    o.mesh_to_nemo = a.mesh_to_nemo ? a.mesh_to_nemo : b.mesh_to_nemo;
    o.model_fingerprint = a.model_fingerprint;
    o.num_templates = a.num_templates + b.num_templates;
    o.image_size = a.image_size;
    return o;
}

}  // namespace nemo::nets
