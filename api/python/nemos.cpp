#include "nemos.hpp"

#include "values.hpp"

#include <pybind11/stl.h>

#include <algorithm>

namespace nemo_py {

namespace {

constexpr std::pair<const char*, nemo_object_tensor> kNemoKeys[] = {
    {"distances", NEMO_DISTANCES},           {"gradients", NEMO_GRADIENTS},
    {"surface_points", NEMO_SURFACE_POINTS}, {"sample_points", NEMO_SAMPLE_POINTS},
    {"features_3d", NEMO_FEATURES_3D},       {"features_3d_updated", NEMO_FEATURES_3D_UPDATED}};

// d[key] is there and not None.
bool given(const py::dict& d, const char* key) { return d.contains(key) && !d[key].is_none(); }

}  // namespace

py::dict nemo_dict(std::vector<api::Nemo>&& nemos) {
    const api::NemoInfo info = nemos.front().info();
    py::dict d = stacked_dict(std::move(nemos), kNemoKeys,
                              [](const api::Nemo& n, nemo_object_tensor w) { return n.tensor(w); });
    d["model_fingerprint"] = info.model_identity;
    d["num_templates"] = info.num_templates;
    d["image_size"] = info.image_size;
    if (info.has_mesh_to_nemo) {
        const api::Similarity& m = info.mesh_to_nemo;
        py::dict s;
        s["scale"] = m.scale;
        s["R"] = std::vector<float>(m.rotation, m.rotation + 9);
        s["t"] = std::vector<float>(m.translation, m.translation + 3);
        d["mesh_to_nemo"] = s;
    }
    return d;
}

FloatArray nemo_field(const py::dict& d, const char* key) {
    if (!d.contains(key)) throw py::value_error(std::string("NeMO: no key `") + key + "`");
    FloatArray a = float_array(d[key], key);
    if (!(a.ndim() == 2 || (a.ndim() == 3 && a.shape(0) == 1)))
        throw py::value_error(std::string("NeMO: `") + key +
                              "` must hold one object, [1, n, c] or [n, c], but got shape " +
                              shape_of(a));
    return a;
}

api::Nemo nemo_from_dict(const py::dict& d) {
    if (!d.contains("features_3d_updated"))
        throw py::value_error("NeMO: no key `features_3d_updated`, make sure you embedded the 3d "
                              "points into the features (point_encoder)");
    nemo_object_arrays arrays;
    nemo_object_arrays_init(&arrays);
    std::vector<FloatArray> keep;
    for (const auto& [key, which] : kNemoKeys) {
        keep.push_back(nemo_field(d, key));
        arrays.data[which] = keep.back().data();
    }
    const FloatArray& f = keep.back();  // features_3d_updated
    arrays.num_points = f.shape(f.ndim() - 2);
    arrays.width = f.shape(f.ndim() - 1);
    const auto columns = [&](nemo_object_tensor which) -> py::ssize_t {
        if (which == NEMO_DISTANCES) return 1;
        if (which == NEMO_FEATURES_3D || which == NEMO_FEATURES_3D_UPDATED) return arrays.width;
        return 3;
    };
    for (size_t i = 0; i < keep.size(); ++i) {
        const FloatArray& a = keep[i];
        const py::ssize_t c = columns(kNemoKeys[i].second);
        if (a.shape(a.ndim() - 2) != arrays.num_points || a.shape(a.ndim() - 1) != c)
            throw py::value_error(std::string("NeMO: `") + kNemoKeys[i].first + "` must be [" +
                                  std::to_string(arrays.num_points) + ", " + std::to_string(c) +
                                  "] (as features_3d_updated), but got shape " + shape_of(a));
    }
    // What a .nemo file records beside the arrays (an official NeMO.pt has none of it).
    std::string missing;
    for (const char* key : {"model_fingerprint", "num_templates", "image_size"})
        if (!given(d, key)) missing += std::string(missing.empty() ? "" : ", ") + key;
    if (!missing.empty())
        throw py::value_error(
            "NeMO: no " + missing + " (encode_images' dict has them, an official NeMO.pt has "
            "not): pass its features_3d_updated array to decode_images, or set "
            "nemo[\"model_fingerprint\"] = model.identity of the weights that encoded it, "
            "nemo[\"image_size\"] = model.image_size, nemo[\"num_templates\"] = the number of "
            "template images");
    const std::string identity = d["model_fingerprint"].cast<std::string>();
    arrays.model_identity = identity.c_str();
    arrays.num_templates = d["num_templates"].cast<int>();
    arrays.image_size = d["image_size"].cast<int>();
    api::Nemo nemo = api::Nemo::create(arrays);
    if (given(d, "mesh_to_nemo")) {
        const py::dict m = d["mesh_to_nemo"];
        const api::Similarity s = similarity(m["R"], m["t"], m["scale"].cast<float>(), "NeMO: mesh_to_nemo");
        nemo.set_mesh_to_nemo(&s);
    }
    return nemo;
}

std::vector<api::Nemo> nemos_from_dicts(const std::vector<py::dict>& dicts) {
    std::vector<api::Nemo> out;
    for (const py::dict& d : dicts) out.push_back(nemo_from_dict(d));
    return out;
}

std::vector<const api::Nemo*> pointers(const std::vector<api::Nemo>& nemos) {
    std::vector<const api::Nemo*> out;
    for (const api::Nemo& n : nemos) out.push_back(&n);
    return out;
}

api::Nemo features_nemo(const float* features, int64_t n, int64_t d, const std::string& identity,
                        int64_t image_size) {
    const std::vector<float> zeros(size_t(n * std::max<int64_t>(d, 3)), 0.0f);
    nemo_object_arrays arrays;
    nemo_object_arrays_init(&arrays);
    arrays.num_points = n;
    arrays.width = d;
    for (auto& p : arrays.data) p = zeros.data();
    arrays.data[NEMO_FEATURES_3D_UPDATED] = features;
    arrays.model_identity = identity.c_str();
    arrays.image_size = int(image_size);
    arrays.num_templates = 1;
    return api::Nemo::create(arrays);
}

}  // namespace nemo_py
