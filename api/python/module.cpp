// nemo_cpp._core: the engine as a Python module, shaped as the official package's
// nemolib.model.Model (same method names, argument names, dict keys and shapes). numpy
// arrays in and out: float32 C-contiguous inputs are read in place, outputs are fresh
// arrays. The GIL is released while the engine runs. nemo::Error becomes ValueError, or
// OSError where a file is read or written.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "geometry/pose.hpp"
#include "nets/nemo.hpp"

namespace py = pybind11;
using nemo::Tensor;

namespace {

// A nemo::Error raised while reading or writing a file (translated to OSError).
struct FileError : std::runtime_error {
    using std::runtime_error::runtime_error;
};

template <class F>
auto file_op(F&& f) {
    try {
        return f();
    } catch (const nemo::Error& e) {
        throw FileError(e.what());
    }
}

using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;

std::string shape_of(const py::array& a) {
    std::string s = "(";
    for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
    return s + (a.ndim() == 1 ? ",)" : ")");
}

// `obj` as float32 C-contiguous: a numpy array that already is one is taken as it is (no
// copy); other float arrays are converted. A torch tensor comes through its own
// detach()/cpu()/__array__ (torch is never imported here). Integer, bool and other dtypes
// are refused unless `integers` (pixel boxes, intrinsics): 8-bit pixels or indices are not
// the [0, 1] floats and coordinates expected.
FloatArray float_array(py::handle obj, const char* what, bool integers = false) {
    py::object o = py::reinterpret_borrow<py::object>(obj);
    if (!py::isinstance<py::array>(o)) {
        if (py::hasattr(o, "detach")) o = o.attr("detach")();
        if (py::hasattr(o, "cpu")) o = o.attr("cpu")();
        o = py::module_::import("numpy").attr("asarray")(o);
    }
    const py::array a = o;
    const char kind = a.dtype().kind();
    if (kind != 'f' && !(integers && (kind == 'i' || kind == 'u')))
        throw py::value_error(std::string(what) + ": dtype " + py::str(a.dtype()).cast<std::string>() +
                              " is not a floating-point type");
    return FloatArray::ensure(a);
}

std::vector<int64_t> dims(const py::array& a) { return {a.shape(), a.shape() + a.ndim()}; }

// A Tensor reading `count` floats of `a` from `offset` in place; it keeps `a` alive (its
// reference is dropped under the GIL, wherever the last Tensor goes).
Tensor view(const FloatArray& a, int64_t offset, std::vector<int64_t> shape) {
    auto* keep = new py::object(a);
    std::shared_ptr<const void> owner(keep, [](const void* p) {
        py::gil_scoped_acquire gil;
        delete static_cast<const py::object*>(p);
    });
    return Tensor::alias(std::move(owner), a.data() + offset, shape);
}

// [t, 3, H, W] planes at `src` -> t images [H, W, 3] (the engine is channels last).
std::vector<Tensor> images_hwc(const float* src, int64_t t, int64_t h, int64_t w) {
    std::vector<Tensor> out;
    for (int64_t i = 0; i < t; ++i) {
        Tensor img = Tensor::empty({h, w, 3});
        const float* plane = src + i * 3 * h * w;
        float* dst = img.data();
        for (int64_t p = 0; p < h * w; ++p)
            for (int c = 0; c < 3; ++c) dst[p * 3 + c] = plane[c * h * w + p];
        out.push_back(std::move(img));
    }
    return out;
}

// The official [b, t, C, H, W] check, then C = 3 (RGB).
FloatArray images_5d(py::handle images) {
    FloatArray a = float_array(images, "images");
    if (a.ndim() != 5)
        throw py::value_error("'images' must have shape [b, t, C, H, W], but got shape " +
                              shape_of(a));
    if (a.shape(2) != 3)
        throw py::value_error("'images' must have 3 (RGB) channels, but got shape " + shape_of(a));
    return a;
}

// A fresh array of `shape` holding parts[0], parts[1], ... one after the other.
py::array_t<float> stacked(const std::vector<int64_t>& shape, const std::vector<Tensor>& parts) {
    py::array_t<float> out(shape);
    float* dst = out.mutable_data();
    int64_t total = 0;
    for (const Tensor& p : parts) total += p.numel();
    NEMO_CHECK(total == out.size(), "internal: ", total, " values for an array of ", out.size());
    for (const Tensor& p : parts) {
        std::memcpy(dst, p.data(), size_t(p.numel()) * sizeof(float));
        dst += p.numel();
    }
    return out;
}

std::vector<int64_t> batched(int64_t b, const Tensor& t) {
    std::vector<int64_t> s{b};
    for (int64_t d : t.shape()) s.push_back(d);
    return s;
}

// The six NeMO arrays of `objs` (one per batch row) as the official dict, [b, n, ...],
// with what our .nemo files record beside them.
py::dict nemo_dict(const std::vector<nemo::NemoObject>& objs) {
    py::dict d;
    const auto field = [&](const char* key, Tensor nemo::NemoObject::*member) {
        std::vector<Tensor> parts;
        for (const auto& o : objs) parts.push_back(o.*member);
        d[key] = stacked(batched(int64_t(objs.size()), parts[0]), parts);
    };
    field("distances", &nemo::NemoObject::distances);
    field("gradients", &nemo::NemoObject::gradients);
    field("surface_points", &nemo::NemoObject::surface_points);
    field("sample_points", &nemo::NemoObject::sample_points);
    field("features_3d", &nemo::NemoObject::features_3d);
    field("features_3d_updated", &nemo::NemoObject::features_3d_updated);
    const nemo::NemoObject& first = objs.front();
    d["model_fingerprint"] = first.model_fingerprint;
    d["num_templates"] = first.num_templates;
    d["image_size"] = first.image_size;
    if (first.mesh_to_nemo) {
        const auto& m = *first.mesh_to_nemo;
        py::dict s;
        s["scale"] = m.scale;
        s["R"] = std::vector<float>(m.rotation.begin(), m.rotation.end());
        s["t"] = std::vector<float>(m.translation.begin(), m.translation.end());
        d["mesh_to_nemo"] = s;
    }
    return d;
}

// One NeMO from a dict of nemo_dict()'s form (arrays [1, n, ...] or [n, ...]). Arrays are
// copied: the object may outlive the call (a Stream keeps it).
nemo::NemoObject nemo_from_dict(const py::dict& d) {
    if (!d.contains("features_3d_updated"))
        throw py::value_error("NeMO: no key `features_3d_updated`, make sure you embedded the 3d "
                              "points into the features (point_encoder)");
    nemo::NemoObject o;
    const auto field = [&](const char* key) {
        if (!d.contains(key)) throw py::value_error(std::string("NeMO: no key `") + key + "`");
        FloatArray a = float_array(d[key], key);
        std::vector<int64_t> s = dims(a);
        if (s.size() == 3) {
            if (s[0] != 1)
                throw py::value_error(std::string("NeMO: `") + key +
                                      "` must hold one object ([1, n, c] or [n, c]), got shape " +
                                      shape_of(a));
            s.erase(s.begin());
        }
        if (s.size() != 2)
            throw py::value_error(std::string("NeMO: `") + key + "` must be [1, n, c] or [n, c], got shape " +
                                  shape_of(a));
        return Tensor::from(s, std::span<const float>(a.data(), size_t(a.size())));
    };
    o.distances = field("distances");
    o.gradients = field("gradients");
    o.surface_points = field("surface_points");
    o.sample_points = field("sample_points");
    o.features_3d = field("features_3d");
    o.features_3d_updated = field("features_3d_updated");
    if (d.contains("model_fingerprint")) o.model_fingerprint = d["model_fingerprint"].cast<std::string>();
    if (d.contains("num_templates")) o.num_templates = d["num_templates"].cast<int>();
    if (d.contains("image_size")) o.image_size = d["image_size"].cast<int>();
    if (d.contains("mesh_to_nemo") && !d["mesh_to_nemo"].is_none()) {
        const py::dict m = d["mesh_to_nemo"];
        nemo::Similarity s;
        s.scale = m["scale"].cast<float>();
        const auto R = m["R"].cast<std::vector<float>>();
        const auto t = m["t"].cast<std::vector<float>>();
        if (R.size() != 9 || t.size() != 3)
            throw py::value_error("NeMO: mesh_to_nemo needs R of 9 and t of 3 values");
        std::copy(R.begin(), R.end(), s.rotation.begin());
        std::copy(t.begin(), t.end(), s.translation.begin());
        o.mesh_to_nemo = s;
    }
    return o;
}

// Decoded maps of b * t rows as the official dict: pts3d [b, t, S, S, 3], the rest [b, t, S, S].
py::dict maps_dict(const nemo::DecodedMaps& m, int64_t b, int64_t t) {
    py::dict d;
    const auto field = [&](const char* key, const Tensor& v) {
        std::vector<int64_t> s{b, t};
        for (int i = 1; i < v.dim(); ++i) s.push_back(v.size(i));
        d[key] = stacked(s, {v});
    };
    field("pts3d", m.pts3d);
    field("conf", m.conf);
    field("depth_scaled", m.depth_scaled);
    field("depth_scaled_conf", m.depth_scaled_conf);
    field("mask", m.mask);
    field("mask_full", m.mask_full);
    return d;
}

nemo::kernels::Precision parse_precision(const std::string& p) {
    if (p != "f32" && p != "bf16")
        throw py::value_error("precision must be \"f32\" or \"bf16\", got \"" + p + "\"");
    return p == "bf16" ? nemo::kernels::Precision::bf16 : nemo::kernels::Precision::f32;
}

py::dict encode_images(const nemo::Model& model, py::handle images, py::handle sample_points,
                       std::optional<uint64_t> seed) {
    const FloatArray imgs = images_5d(images);
    const int64_t b = imgs.shape(0), t = imgs.shape(1), h = imgs.shape(3), w = imgs.shape(4);
    if (b < 1 || t < 1) throw py::value_error("'images' holds no image: shape " + shape_of(imgs));
    std::vector<Tensor> points;  // one [n, 3] per batch row, or none: n random points each
    int64_t random_n = 0;
    if (py::isinstance<py::int_>(sample_points)) {
        random_n = sample_points.cast<int64_t>();
        if (random_n < 1)
            throw py::value_error("'sample_points' must be a positive count, got " +
                                  std::to_string(random_n));
    } else {
        const FloatArray p = float_array(sample_points, "sample_points");
        if (p.ndim() != 3 || p.shape(2) != 3)
            throw py::value_error("'sample_points' tensor must have shape [b, n, 3], but got shape " +
                                  shape_of(p));
        if (p.shape(0) != b)
            throw py::value_error("Sample points has to have the same batch size as input images: " +
                                  shape_of(p) + " for images " + shape_of(imgs));
        for (int64_t i = 0; i < b; ++i)
            points.push_back(view(p, i * p.shape(1) * 3, {p.shape(1), 3}));
    }
    const uint64_t base = seed ? *seed : std::random_device{}();
    std::vector<nemo::NemoObject> objs;
    {
        py::gil_scoped_release release;
        for (int64_t i = 0; i < b; ++i) {
            const auto templates = images_hwc(imgs.data() + i * t * 3 * h * w, t, h, w);
            objs.push_back(random_n ? model.encode(templates, random_n, base + uint64_t(i))
                                    : model.encode(templates, points[size_t(i)]));
        }
    }
    return nemo_dict(objs);
}

// features_3d [b, n, d] (or [n, d] for b = 1), or a NeMO dict; one NeMO per batch row.
std::vector<nemo::NemoObject> decoder_nemos(const nemo::Model& model, py::handle features,
                                            int64_t b) {
    if (py::isinstance<py::dict>(features)) {
        if (b != 1)
            throw py::value_error("decode_images: a NeMO dict holds one object, but images has " +
                                  std::to_string(b) + " batch rows");
        return {nemo_from_dict(py::reinterpret_borrow<py::dict>(features))};
    }
    const FloatArray f = float_array(features, "features_3d");
    const bool batched_rows = f.ndim() == 3;
    if (!(batched_rows || f.ndim() == 2) || (batched_rows && f.shape(0) != b) ||
        (!batched_rows && b != 1))
        throw py::value_error("'features_3d' must have shape [b, n, c] with b = " + std::to_string(b) +
                              " (the images' batch size), but got shape " + shape_of(f));
    const int64_t n = f.shape(f.ndim() - 2), d = f.shape(f.ndim() - 1);
    std::vector<nemo::NemoObject> objs(static_cast<size_t>(b));
    for (int64_t i = 0; i < b; ++i) {
        objs[size_t(i)].features_3d_updated = view(f, i * n * d, {n, d});
        objs[size_t(i)].model_fingerprint = model.identity();  // plain features: no identity to check
    }
    return objs;
}

py::dict decode_images(const nemo::Model& model, py::handle images, py::handle features,
                       bool force) {
    const FloatArray imgs = images_5d(images);
    const int64_t b = imgs.shape(0), t = imgs.shape(1), h = imgs.shape(3), w = imgs.shape(4);
    if (b < 1 || t < 1) throw py::value_error("'images' holds no image: shape " + shape_of(imgs));
    const std::vector<nemo::NemoObject> objs = decoder_nemos(model, features, b);
    nemo::DecodedMaps maps;
    {
        py::gil_scoped_release release;
        // Row i * t + j: query j of batch row i against NeMO i, in one batch.
        const Tensor queries = nemo::preprocess_images(images_hwc(imgs.data(), b * t, h, w),
                                                       model.image_size());
        std::vector<nemo::Model::Memory> memories;
        for (const auto& o : objs) memories.push_back(model.project(o, force));
        std::vector<const nemo::Model::Memory*> memory_of;
        std::vector<int64_t> query_of;
        for (int64_t i = 0; i < b * t; ++i) {
            memory_of.push_back(&memories[size_t(i / t)]);
            query_of.push_back(i);
        }
        maps = model.decode_preprocessed(queries, memory_of, query_of);
    }
    return maps_dict(maps, b, t);
}

py::array_t<float> point_encoder(const nemo::Model& model, py::handle points) {
    const FloatArray p = float_array(points, "points");
    if (p.ndim() < 2 || p.ndim() > 3 || p.shape(p.ndim() - 1) != 3)
        throw py::value_error("'points' must have shape [b, n, 3] or [n, 3], but got shape " +
                              shape_of(p));
    const int64_t rows = p.size() / 3;
    const Tensor q = view(p, 0, {rows, 3});
    if (const int64_t bad = nemo::first_non_finite(q.values()); bad >= 0)
        throw py::value_error("point_encoder: points hold a non-finite value at flat index " +
                              std::to_string(bad));
    Tensor out;
    {
        py::gil_scoped_release release;
        out = model.encoder().encode_points(q);
    }
    std::vector<int64_t> shape = dims(p);
    shape.back() = out.size(1);
    return stacked(shape, {out});
}

// PnP on every decoded crop (b * t of them), as the official _pnp_pose_estimation: crop
// row k was cut along scene_bboxes[k] (square, x0, y0, x1, y1) from an image of camera
// intrinsic[k] (3x3); one box or camera is shared by every crop.
// (A method for the official call shape; it needs nothing of the model.)
std::vector<nemo::geometry::PoseResult> estimate_poses(
    const nemo::Model&, py::dict xyz_results, py::handle scene_bboxes, py::handle intrinsic, double conf_threshold,
    double nemo_scale_factor, double confidence, int iterations, double reprojection_error,
    double min_inlier_ratio, bool verbose) {
    for (const char* key : {"pts3d", "conf"})
        if (!xyz_results.contains(key))
            throw py::value_error(std::string("xyz_results: no key `") + key + "`");
    const FloatArray pts = float_array(xyz_results["pts3d"], "pts3d");
    const FloatArray conf = float_array(xyz_results["conf"], "conf");
    if (pts.ndim() != 5 || pts.shape(4) != 3 || conf.ndim() != 4 ||
        !std::equal(conf.shape(), conf.shape() + 4, pts.shape()))
        throw py::value_error("xyz_results: pts3d must be [b, t, h, w, 3] and conf [b, t, h, w], got " +
                              shape_of(pts) + " and " + shape_of(conf));
    const int64_t crops = pts.shape(0) * pts.shape(1), S = pts.shape(2);
    if (pts.shape(3) != S) throw py::value_error("xyz_results: maps are not square: " + shape_of(pts));
    const FloatArray boxes = float_array(scene_bboxes, "scene_bboxes", true);
    const FloatArray K = float_array(intrinsic, "intrinsic", true);
    if (boxes.size() != 4 * crops && boxes.size() != 4)
        throw py::value_error("scene_bboxes: one box (x0, y0, x1, y1) per crop (" +
                              std::to_string(crops) + ") expected, got shape " + shape_of(boxes));
    if (K.size() != 9 * crops && K.size() != 9)
        throw py::value_error("intrinsic: one 3x3 matrix per crop (" + std::to_string(crops) +
                              ") expected, got shape " + shape_of(K));
    nemo::geometry::PoseParams params;
    params.conf_threshold = conf_threshold;
    params.nemo_scale = nemo_scale_factor;
    params.ransac_confidence = confidence;
    params.ransac_iterations = iterations;
    params.reprojection_error = reprojection_error;
    params.min_inlier_ratio = min_inlier_ratio;
    std::vector<Tensor> pts_k, conf_k;  // made under the GIL (they hold the arrays)
    for (int64_t k = 0; k < crops; ++k) {
        pts_k.push_back(view(pts, k * S * S * 3, {S, S, 3}));
        conf_k.push_back(view(conf, k * S * S, {S, S}));
    }
    std::vector<nemo::geometry::PoseResult> results;
    {
        py::gil_scoped_release release;
        for (int64_t k = 0; k < crops; ++k) {
            const float* bx = boxes.data() + (boxes.size() == 4 ? 0 : 4 * k);
            const float* m = K.data() + (K.size() == 9 ? 0 : 9 * k);
            NEMO_CHECK(m[1] == 0 && m[3] == 0 && m[6] == 0 && m[7] == 0 && m[8] == 1,
                       "intrinsic ", k, ": expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]");
            const nemo::geometry::Intrinsics intr{m[0], m[4], m[2], m[5]};
            const nemo::geometry::Box box{bx[0], bx[1], bx[2], bx[3]};
            results.push_back(nemo::geometry::estimate_pose(pts_k[size_t(k)], conf_k[size_t(k)],
                                                            box, intr, params));
        }
    }
    if (verbose)
        for (size_t k = 0; k < results.size(); ++k)
            py::print("PnP for image", k, ":",
                      results[k].ok ? "inlier ratio " + std::to_string(results[k].inlier_ratio)
                                    : results[k].reason);
    return results;
}

py::array_t<double> pose_array(const nemo::geometry::Pose4& T) {
    py::array_t<double> a({4, 4});
    std::memcpy(a.mutable_data(), T.data(), sizeof(double) * 16);
    return a;
}

}  // namespace

PYBIND11_MODULE(_core, m) {
    m.doc() = "nemo.cpp: the NeMO engine as a Python module (see nemo_cpp's docstring)";
    py::register_exception<FileError>(m, "FileError", PyExc_OSError);
    py::register_exception_translator([](std::exception_ptr p) {
        try {
            if (p) std::rethrow_exception(p);
        } catch (const nemo::Error& e) {
            PyErr_SetString(PyExc_ValueError, e.what());
        }
    });

    py::class_<nemo::geometry::PoseResult>(m, "PoseResult",
                                           "One crop's PnP: ok, T (4x4 or None), inlier_ratio, "
                                           "valid_points, inliers, reason (why not ok)")
        .def_readonly("ok", &nemo::geometry::PoseResult::ok)
        .def_property_readonly("T",
                               [](const nemo::geometry::PoseResult& r) -> py::object {
                                   if (!r.ok) return py::none();
                                   return pose_array(r.T);
                               })
        .def_readonly("inlier_ratio", &nemo::geometry::PoseResult::inlier_ratio)
        .def_readonly("valid_points", &nemo::geometry::PoseResult::valid_points)
        .def_readonly("inliers", &nemo::geometry::PoseResult::inliers)
        .def_readonly("reason", &nemo::geometry::PoseResult::reason)
        .def("__repr__", [](const nemo::geometry::PoseResult& r) {
            return r.ok ? "PoseResult(ok, inlier_ratio=" + std::to_string(r.inlier_ratio) + ")"
                        : "PoseResult(failed: " + r.reason + ")";
        });

    py::class_<nemo::Model>(m, "Model",
                            "A loaded weights file. Methods are safe to call from several "
                            "threads at once; the GIL is released while the engine runs.")
        .def_static(
            "from_checkpoint",
            [](const std::string& path, const std::string& precision, std::optional<int> threads,
               py::object device) {
                if (!device.is_none() && py::str(device).cast<std::string>() != "cpu")
                    throw py::value_error("nemo_cpp runs on the CPU; device " +
                                          py::str(device).cast<std::string>() + " is not available");
                if (threads) {
                    if (*threads < 1)
                        throw py::value_error("threads must be at least 1, got " +
                                              std::to_string(*threads));
                    nemo::set_num_threads(*threads);
                }
                nemo::LoadOptions options;
                options.precision = parse_precision(precision);
                py::gil_scoped_release release;
                return file_op([&] { return nemo::Model::load(path, options); });
            },
            py::arg("path"), py::arg("precision") = "f32", py::arg("threads") = py::none(),
            py::arg("device") = py::none(),
            "Loads a weights file (.safetensors, converted or pre-packed). precision: \"f32\" "
            "(PyTorch's results) or \"bf16\". threads: the engine's thread count (process-wide).")
        .def("encode_images", &encode_images, py::arg("images"),
             py::arg("sample_points") = 1000, py::arg("seed") = py::none(),
             "images [b, t, 3, H, W] in [0, 1] (template views, the first the anchor); "
             "sample_points: a count (uniform in [-1, 1]^3, from `seed`, else random) or [b, n, 3]. "
             "Returns distances [b,n,1], gradients, surface_points, sample_points [b,n,3], "
             "features_3d, features_3d_updated [b,n,d] and the NeMO's model_fingerprint, "
             "num_templates, image_size.")
        .def("point_encoder", &point_encoder, py::arg("points"),
             "[b, n, 3] or [n, 3] -> [..., d]: features_3d + point_encoder(surface_points) is "
             "features_3d_updated.")
        .def("decode_images", &decode_images, py::arg("images"), py::arg("features_3d"),
             py::arg("force") = false,
             "images [b, t, 3, H, W] in [0, 1] against features_3d [b, n, d] (the NeMOs' "
             "features_3d_updated) or a NeMO dict (its model checked unless force). Returns "
             "pts3d [b,t,S,S,3], conf, depth_scaled, depth_scaled_conf, mask, mask_full [b,t,S,S].")
        .def("estimate_poses", &estimate_poses, py::arg("xyz_results"), py::arg("scene_bboxes"),
             py::arg("intrinsic"), py::arg("conf_threshold") = 0.1,
             py::arg("nemo_scale_factor") = 1.0, py::arg("confidence") = 0.99999,
             py::arg("iterationsCount") = 100000, py::arg("reprojectionError") = 5.0,
             py::arg("min_inlier_ratio") = 0.0, py::arg("verbose") = false,
             "forward(\"pnp_pose_estimation\", ...)'s work with a PoseResult per crop (its reason "
             "when it fails).")
        .def(
            "forward",
            [](py::object self, const std::string& run, py::args args, py::kwargs kwargs) -> py::object {
                if (run == "nemo") return self.attr("encode_images")(*args, **kwargs);
                if (run == "xyz") return self.attr("decode_images")(*args, **kwargs);
                if (run != "pnp_pose_estimation")
                    throw py::attribute_error("Unknown run type run='" + run + "'");
                py::list poses;
                for (py::handle r : self.attr("estimate_poses")(*args, **kwargs))
                    poses.append(r.attr("T"));
                return poses;
            },
            py::arg("run"),
            "\"nemo\" (encode_images), \"xyz\" (decode_images) or \"pnp_pose_estimation\" "
            "(xyz_results, scene_bboxes, intrinsic, ...: a 4x4 array or None per crop).")
        .def("eval", [](py::object self) { return self; }, "No-op (inference only), as nn.Module.eval")
        .def_property_readonly("input_size", &nemo::Model::image_size)
        .def_property_readonly("image_size", &nemo::Model::image_size)
        .def_property_readonly("width", &nemo::Model::width)
        .def_property_readonly("identity", &nemo::Model::identity)
        .def_property_readonly("path", &nemo::Model::path)
        .def_property_readonly("precision", [](const nemo::Model& model) {
            return model.precision() == nemo::kernels::Precision::bf16 ? "bf16" : "f32";
        });

    m.def(
        "load_nemo",
        [](const std::string& path) {
            nemo::NemoObject o;
            {
                py::gil_scoped_release release;
                o = file_op([&] { return nemo::NemoObject::load(path); });
            }
            py::dict d = nemo_dict({o});
            d["scale_factor"] = py::none();
            return d;
        },
        py::arg("path"), "A .nemo file as encode_images' dict ([1, n, ...] arrays).");
    m.def(
        "save_nemo",
        [](const py::dict& nemo_data, const std::string& path) {
            if (nemo_data.contains("scale_factor") && !nemo_data["scale_factor"].is_none())
                throw py::value_error("save_nemo: a .nemo file keeps no scale_factor; pass it to "
                                      "pnp as nemo_scale_factor");
            nemo::NemoObject o = nemo_from_dict(nemo_data);
            if (o.model_fingerprint.empty())
                throw py::value_error("save_nemo: no `model_fingerprint` (encode_images' dict has it)");
            py::gil_scoped_release release;
            o.validate(path);
            file_op([&] { o.save(path); });
        },
        py::arg("nemo_data"), py::arg("out_path"),
        "Writes one NeMO (a dict of encode_images' form, batch 1) as a .nemo file, atomically.");
    m.def(
        "load_image",
        [](const std::string& path) {
            Tensor t;
            {
                py::gil_scoped_release release;
                t = file_op([&] { return nemo::image_to_tensor(nemo::load_image(path)); });
            }
            const int64_t h = t.size(0), w = t.size(1);
            py::array_t<float> out({int64_t(1), int64_t(3), h, w});
            float* dst = out.mutable_data();
            for (int64_t p = 0; p < h * w; ++p)
                for (int c = 0; c < 3; ++c) dst[c * h * w + p] = t.data()[p * 3 + c];
            return out;
        },
        py::arg("path"),
        "A PNG/JPEG/BMP file as [1, 3, H, W] float32 in [0, 1] (its own size; the model's "
        "transform resizes).");
}
