// Model (load, encode, decode, point encoder, NeMO edits, the official forward) and Stream.
#include "model.hpp"

#include "arrays.hpp"
#include "errors.hpp"
#include "nemos.hpp"
#include "values.hpp"

#include <pybind11/stl.h>

#include <optional>
#include <random>

namespace nemo_py {

namespace {

constexpr std::pair<const char*, nemo_map> kMapKeys[] = {
    {"pts3d", NEMO_MAP_PTS3D},
    {"conf", NEMO_MAP_CONF},
    {"depth_scaled", NEMO_MAP_DEPTH_SCALED},
    {"depth_scaled_conf", NEMO_MAP_DEPTH_SCALED_CONF},
    {"mask", NEMO_MAP_MASK},
    {"mask_full", NEMO_MAP_MASK_FULL}};

api::Array map_of(const api::Outputs& o, nemo_map which) { return o.map(which); }

// Decoded maps of every batch row (row i: its t queries) as the official dict:
// pts3d [b, t, S, S, 3], the others [b, t, S, S].
py::dict maps_dict(std::vector<api::Outputs>&& rows) { return stacked_dict(std::move(rows), kMapKeys, map_of); }

// Maps of one Outputs as a dict of [rows, S, S(, 3)] views (the arrays keep it alive).
py::dict rows_dict(api::Outputs&& o) {
    const py::capsule base = keeper(std::move(o));
    const auto& out = *static_cast<const api::Outputs*>(base.get_pointer());
    py::dict d;
    for (const auto& [key, which] : kMapKeys) d[key] = view(out.map(which), base, true);
    return d;
}

// The thread count argument: None (all cores) or at least 1.
int thread_count(std::optional<int> threads) {
    if (threads && *threads < 1)
        throw py::value_error("threads must be at least 1, got " + std::to_string(*threads));
    return threads.value_or(0);
}

void set_threads(Model& m, std::optional<int> threads) { m.model.set_threads(thread_count(threads)); }

std::optional<int> threads(const Model& m) {
    const int n = m.model.info().threads;
    return n ? std::optional<int>(n) : std::nullopt;
}

Model from_checkpoint(const std::string& path, const std::string& precision_name,
                      std::optional<int> threads, py::handle device) {
    check_device(device);
    const api::LoadOptions options(precision(precision_name), thread_count(threads));
    py::gil_scoped_release release;
    api::Model model = file_op([&] { return api::Model::load(path, options); });
    api::ModelInfo info = model.info();
    return Model{std::move(model), std::move(info)};
}

py::dict encode_images(const Model& m, py::handle images, py::handle sample_points,
                       std::optional<uint64_t> seed) {
    const ImageArray imgs(images, "images", ImageArray::Batch);
    const int64_t b = imgs.array.shape(0), t = imgs.array.shape(1);
    std::optional<FloatArray> points;  // [b, n, 3], or none: `count` random points each
    int64_t count = 0;
    if (py::isinstance<py::int_>(sample_points)) {
        count = sample_points.cast<int64_t>();
        if (count < 1)
            throw py::value_error("'sample_points' must be a positive count, got " + std::to_string(count));
    } else {
        points = float_array(sample_points, "sample_points");
        if (points->ndim() != 3 || points->shape(2) != 3)
            throw py::value_error("'sample_points' tensor must have shape [b, n, 3], but got shape " +
                                  shape_of(*points));
        if (points->shape(0) != b)
            throw py::value_error("Sample points has to have the same batch size as input images: " +
                                  shape_of(*points) + " for images " + shape_of(imgs.array));
    }
    const uint64_t base = seed ? *seed : std::random_device{}();
    std::vector<api::Nemo> nemos;
    {
        py::gil_scoped_release release;
        std::vector<float> pixels;
        for (int64_t i = 0; i < b; ++i) {
            const auto templates = imgs.hwc(i * t, t, pixels);
            const int64_t n = points ? points->shape(1) : 0;
            nemos.push_back(m.model.encode(
                templates, points ? api::EncodeOptions::points({points->data() + i * n * 3, size_t(n * 3)})
                                  : api::EncodeOptions::random(count, base + uint64_t(i))));
        }
    }
    return nemo_dict(std::move(nemos));
}

py::array_t<float> point_encoder(const Model& m, py::handle points) {
    const FloatArray p = float_array(points, "points");
    if (p.ndim() < 2 || p.ndim() > 3 || p.shape(p.ndim() - 1) != 3)
        throw py::value_error("'points' must have shape [b, n, 3] or [n, 3], but got shape " +
                              shape_of(p));
    Shape shape(p.shape(), p.shape() + p.ndim());
    shape.back() = py::ssize_t(m.info.width);
    py::array_t<float> out(shape);  // written by the library in place
    float* dst = out.mutable_data();
    py::gil_scoped_release release;
    api::check(nemo_model_point_encoder(m.model.get(), p.data(), p.size() / 3, dst));
    return out;
}

// The official extract_feature: normalized images [b, 3, s, s] -> the ViT's tokens
// [b, D, s / P, s / P] (channels first both ways, as the official; the library's are last).
py::array_t<float> extract_feature(const Model& m, py::handle images) {
    const FloatArray x = float_array(images, "x");
    if (x.ndim() != 4 || x.shape(1) != 3 || x.shape(2) != x.shape(3))
        throw py::value_error("'x' must have shape [b, 3, s, s] (normalized images), but got shape " +
                              shape_of(x));
    const int64_t b = x.shape(0), side = x.shape(2), P = m.info.patch, D = m.info.vit_width;
    if (P < 1 || side % P != 0)
        throw py::value_error("'x' is " + std::to_string(side) + " px wide: not a multiple of the patch " +
                              std::to_string(P));
    const int64_t g = side / P, hw = side * side;
    py::array_t<float> out({b, D, g, g});
    float* dst = out.mutable_data();
    {
        py::gil_scoped_release release;
        std::vector<float> last(size_t(b * hw * 3));
        for (int64_t i = 0; i < b; ++i)
            for (int64_t c = 0; c < 3; ++c)
                for (int64_t p = 0; p < hw; ++p) last[size_t((i * hw + p) * 3 + c)] = x.data()[(i * 3 + c) * hw + p];
        std::vector<float> tokens(size_t(b * g * g * D));
        api::check(nemo_model_vit_tokens(m.model.get(), last.data(), b, side, tokens.data()));
        for (int64_t i = 0; i < b; ++i)
            for (int64_t p = 0; p < g * g; ++p)
                for (int64_t c = 0; c < D; ++c) dst[(i * D + c) * g * g + p] = tokens[size_t((i * g * g + p) * D + c)];
    }
    return out;
}

// A decode call's `timings` argument: None, or a dict to fill with the call's milliseconds
// by stage (summed over its decodes).
class Timings {
public:
    explicit Timings(py::object dict) : dict_(std::move(dict)) {
        if (!dict_.is_none() && !py::isinstance<py::dict>(dict_))
            throw py::value_error("timings: a dict to fill, or None");
    }
    // The options of one decode, timed when a dict was given.
    api::DecodeOptions options(bool force) {
        api::DecodeOptions o = api::DecodeOptions::forced(force);
        if (!dict_.is_none()) o.time(step_);
        return o;
    }
    // After each decode: its stages added to the call's.
    void add() {
        sum_.preprocess_ms += step_.preprocess_ms;
        sum_.backbone_ms += step_.backbone_ms;
        sum_.tokens_ms += step_.tokens_ms;
        sum_.head_ms += step_.head_ms;
    }
    void fill() const {
        if (dict_.is_none()) return;
        dict_["preprocess_ms"] = sum_.preprocess_ms;
        dict_["backbone_ms"] = sum_.backbone_ms;
        dict_["tokens_ms"] = sum_.tokens_ms;
        dict_["head_ms"] = sum_.head_ms;
    }

private:
    py::object dict_;
    api::DecodeTimings step_, sum_;
};

py::dict decode_images(const Model& m, py::handle images, py::handle features, bool force,
                       py::object timings) {
    const ImageArray imgs(images, "images", ImageArray::Batch);
    const int64_t b = imgs.array.shape(0), t = imgs.array.shape(1);
    Timings times(std::move(timings));
    std::vector<api::Nemo> nemos;
    std::optional<FloatArray> f;
    if (py::isinstance<py::dict>(features)) {
        if (b != 1)
            throw py::value_error("decode_images: a NeMO dict holds one object, but images has " +
                                  std::to_string(b) + " batch rows");
        nemos.push_back(nemo_from_dict(py::reinterpret_borrow<py::dict>(features)));
    } else {
        f = float_array(features, "features_3d");
        if (!((f->ndim() == 3 && f->shape(0) == b) || (f->ndim() == 2 && b == 1)))
            throw py::value_error("'features_3d' must have shape [b, n, c] with b = " +
                                  std::to_string(b) + " (the images' batch size), but got shape " +
                                  shape_of(*f));
    }
    std::vector<api::Outputs> rows;  // row i: its t queries against NeMO i
    {
        py::gil_scoped_release release;
        if (f) {
            const int64_t n = f->shape(f->ndim() - 2), d = f->shape(f->ndim() - 1);
            for (int64_t i = 0; i < b; ++i)
                nemos.push_back(features_nemo(f->data() + i * n * d, n, d, m.info.identity, m.info.image_size));
        }
        std::vector<float> pixels;
        for (int64_t i = 0; i < b; ++i) {
            rows.push_back(m.model.decode(nemos[size_t(i)], imgs.hwc(i * t, t, pixels), times.options(force)));
            times.add();
        }
    }
    times.fill();
    return maps_dict(std::move(rows));
}

py::dict transform(const Model& m, const py::dict& nemo, py::handle rotation, py::handle translation,
                   float scale, bool force) {
    const api::Similarity T = similarity(rotation, translation, scale, "transform");
    const api::Nemo obj = nemo_from_dict(nemo);
    std::vector<api::Nemo> out;
    {
        py::gil_scoped_release release;
        out.push_back(m.model.transform(obj, T, force));
    }
    return nemo_dict(std::move(out));
}

py::dict concat(const Model& m, const std::vector<py::dict>& nemos, bool force) {
    const std::vector<api::Nemo> objs = nemos_from_dicts(nemos);
    std::vector<api::Nemo> out;
    {
        py::gil_scoped_release release;
        out.push_back(m.model.concat(pointers(objs), force));
    }
    return nemo_dict(std::move(out));
}

py::object forward(py::object self, const std::string& run, py::args args, py::kwargs kwargs) {
    if (run == "nemo") return self.attr("encode_images")(*args, **kwargs);
    if (run == "xyz") return self.attr("decode_images")(*args, **kwargs);
    if (run != "pnp_pose_estimation") throw py::attribute_error("Unknown run type run='" + run + "'");
    py::list poses;
    for (py::handle r : self.attr("estimate_poses")(*args, **kwargs)) poses.append(r.attr("T"));
    return poses;
}

// A stream: NeMOs whose K/V are projected once, decoded against frame after frame.
struct Stream {
    api::Stream stream;
    size_t nemos = 0;
};

Stream make_stream(const Model& model, const std::vector<py::dict>& nemos, bool force) {
    const std::vector<api::Nemo> objs = nemos_from_dicts(nemos);
    py::gil_scoped_release release;
    return Stream{api::Stream(model.model, pointers(objs), force), objs.size()};
}

// Crops against the stream's NeMOs, crop i against NeMO pairs[i] (row i), or every crop
// against every NeMO (row k * crops + i) when pairs is empty.
py::dict decode_crops(const Stream& s, const ImageArray& crops, const std::vector<int64_t>& pairs,
                      py::object timings) {
    Timings times(std::move(timings));
    api::Outputs out;
    {
        py::gil_scoped_release release;
        std::vector<float> pixels;
        out = s.stream.decode(crops.hwc(0, crops.count, pixels), times.options(false).pair(pairs));
        times.add();
    }
    times.fill();
    return rows_dict(std::move(out));
}

// Without nemo_of, as many crops as NeMOs: crop k against NeMO k.
py::dict stream_decode(const Stream& s, py::handle crops, std::optional<std::vector<int64_t>> nemo_of,
                       py::object timings) {
    const ImageArray a(crops, "crops", ImageArray::Crops);
    std::vector<int64_t> pairs = nemo_of.value_or(std::vector<int64_t>());
    if (!nemo_of && a.count > 1 && size_t(a.count) == s.nemos)
        for (int64_t k = 0; k < a.count; ++k) pairs.push_back(k);
    return decode_crops(s, a, pairs, std::move(timings));
}

py::dict stream_decode_with(const Stream& s, int64_t k, py::handle crops, py::object timings) {
    const ImageArray a(crops, "crops", ImageArray::Crops);
    return decode_crops(s, a, std::vector<int64_t>(size_t(a.count), k), std::move(timings));
}

}  // namespace

void bind_model(py::module_& m) {
    py::class_<Model>(m, "Model",
                      "A loaded weights file. Methods may be called from several threads at "
                      "once; the GIL is released while the engine runs.")
        .def_static("from_checkpoint", &from_checkpoint, py::arg("path"), py::arg("precision") = "f32",
                    py::arg("threads") = py::none(), py::arg("device") = py::none(),
                    "Loads a weights file (.safetensors, converted or pre-packed). precision: \"f32\" "
                    "(PyTorch's results), \"bf16\" or \"int8\" (8-bit dot products: faster on CPUs "
                    "with VNNI or Arm dotprod, less exact; measure it with nemo-cpp "
                    "compare-precision). threads: this model's thread count (all cores without).")
        .def("encode_images", &encode_images, py::arg("images"), py::arg("sample_points") = 1000,
             py::arg("seed") = py::none(),
             "images [b, t, 3, H, W] in [0, 1] (template views, the first the anchor); "
             "sample_points: a count (uniform in [-1, 1]^3, from `seed`, else random) or [b, n, 3]. "
             "Returns distances [b,n,1], gradients, surface_points, sample_points [b,n,3], "
             "features_3d, features_3d_updated [b,n,d] and the NeMO's model_fingerprint, "
             "num_templates, image_size.")
        .def("point_encoder", &point_encoder, py::arg("points"),
             "[b, n, 3] or [n, 3] -> [..., d]: features_3d + point_encoder(surface_points) is "
             "features_3d_updated.")
        .def("extract_feature", &extract_feature, py::arg("x"),
             "x: normalized images [b, 3, s, s] (s a multiple of the patch) -> the ViT's last-layer "
             "tokens after its final norm [b, D, s/P, s/P], as the official extract_feature.")
        .def("decode_images", &decode_images, py::arg("images"), py::arg("features_3d"),
             py::arg("force") = false, py::kw_only(), py::arg("timings") = py::none(),
             "images [b, t, 3, H, W] in [0, 1] against features_3d [b, n, d] (the NeMOs' "
             "features_3d_updated) or a NeMO dict (its model checked unless force). Returns "
             "pts3d [b,t,S,S,3], conf, depth_scaled, depth_scaled_conf, mask, mask_full [b,t,S,S]. "
             "timings: a dict to fill with the milliseconds by stage (preprocess_ms, "
             "backbone_ms, tokens_ms, head_ms).")
        .def("set_threads", &set_threads, py::arg("threads"),
             "This model's thread count from its next call on, its streams' included (None: all "
             "cores).")
        .def_property_readonly("threads", &threads,
                               "The thread count set (at load or by set_threads); None: all cores.")
        .def("forward", &forward, py::arg("run"),
             "\"nemo\" (encode_images), \"xyz\" (decode_images) or \"pnp_pose_estimation\" "
             "(xyz_results, scene_bboxes, intrinsic, ...: a 4x4 array or None per crop).")
        .def("transform", &transform, py::arg("nemo"), py::arg("rotation"), py::arg("translation"),
             py::arg("scale") = 1.0f, py::arg("force") = false,
             "The NeMO moved by p -> scale * R p + t (nemo transform): gradients rotated, distances "
             "scaled, features_3d_updated recomputed")
        .def("concat", &concat, py::arg("nemos"), py::arg("force") = false,
             "The union of NeMOs of one object and anchor, in order (nemo merge)")
        .def("eval", [](py::object self) { return self; }, "No-op (inference only), as nn.Module.eval")
        .def_property_readonly("input_size", [](const Model& m) { return m.info.image_size; })
        .def_property_readonly("image_size", [](const Model& m) { return m.info.image_size; })
        .def_property_readonly("width", [](const Model& m) { return m.info.width; })
        .def_property_readonly("identity", [](const Model& m) { return m.info.identity; })
        .def_property_readonly("path", [](const Model& m) { return m.info.path; })
        .def_property_readonly("precision", [](const Model& m) {
            return std::string(api::precision_name(m.info.precision));
        });

    py::class_<Stream>(m, "Stream",
                       "NeMOs (dicts) whose K/V are projected once, then decoded against frame "
                       "after frame; maps come back as [rows, S, S(, 3)]")
        .def(py::init(&make_stream), py::arg("model"), py::arg("nemos"), py::arg("force") = false)
        .def("decode", &stream_decode, py::arg("crops"), py::arg("nemo_of") = py::none(), py::kw_only(),
             py::arg("timings") = py::none(),
             "crops [n, 3, H, W]: crop i against NeMO nemo_of[i] (row i); without nemo_of one crop "
             "per NeMO (row k), else every crop against every NeMO (row k * n + i). At the model's "
             "thread count of the call. timings: as decode_images'.")
        .def("decode_with", &stream_decode_with, py::arg("k"), py::arg("crops"), py::kw_only(),
             py::arg("timings") = py::none(), "crops [n, 3, H, W] against NeMO k alone, row i = crop i");
}

}  // namespace nemo_py
