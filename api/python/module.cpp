// nemo_cpp._core: the engine as a Python module, a client of the public C++ face
// (<nemo/nemo.hpp>, nemo::api), shaped as the official package's nemolib.model.Model (same
// method names, argument names, dict keys and shapes). numpy arrays in and out: float32
// C-contiguous inputs are read in place, outputs are new arrays. The GIL is released while
// the engine runs. Errors: the library's status picks the exception (ValueError for bad
// arguments and refusals, OSError where a file is read or written).
#include <nemo/nemo.hpp>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <optional>
#include <random>
#include <string>
#include <vector>

namespace py = pybind11;
namespace api = nemo::api;

namespace {

// A library failure while reading or writing a file (translated to OSError).
struct FileError : std::runtime_error {
    using std::runtime_error::runtime_error;
};

template <class F>
auto file_op(F&& f) {
    try {
        return f();
    } catch (const api::Error& e) {
        if (e.status() == NEMO_ERROR_FAILED) throw FileError(e.what());
        throw;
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

// [count, 3, H, W] planes at `src` -> `count` RGB images [H, W, 3] (the library's layout),
// in `pixels`; the returned images point into it.
std::vector<api::Image> images_hwc(const float* src, int64_t count, int64_t h, int64_t w,
                                   std::vector<float>& pixels) {
    const int64_t plane = h * w;
    pixels.resize(size_t(count * 3 * plane));
    std::vector<api::Image> out;
    for (int64_t i = 0; i < count; ++i) {
        const float* in = src + i * 3 * plane;
        float* dst = pixels.data() + i * 3 * plane;
        for (int64_t p = 0; p < plane; ++p)
            for (int c = 0; c < 3; ++c) dst[p * 3 + c] = in[c * plane + p];
        out.push_back({dst, h, w});
    }
    return out;
}

// The official [b, t, C, H, W] check, then C = 3 (RGB) and at least one image.
FloatArray images_5d(py::handle images) {
    FloatArray a = float_array(images, "images");
    if (a.ndim() != 5)
        throw py::value_error("'images' must have shape [b, t, C, H, W], but got shape " +
                              shape_of(a));
    if (a.shape(2) != 3)
        throw py::value_error("'images' must have 3 (RGB) channels, but got shape " + shape_of(a));
    if (a.shape(0) < 1 || a.shape(1) < 1)
        throw py::value_error("'images' holds no image: shape " + shape_of(a));
    return a;
}

std::vector<py::ssize_t> shape_vec(const api::Array& a, std::vector<py::ssize_t> prefix = {}) {
    for (int i = 0; i < a.rank; ++i) prefix.push_back(a.shape[i]);
    return prefix;
}

// A new array of `shape` holding parts[0], parts[1], ... one after the other (the
// library's views are valid only while their handles live).
py::array_t<float> stacked(const std::vector<py::ssize_t>& shape, const std::vector<api::Array>& parts) {
    py::array_t<float> out(shape);
    float* dst = out.mutable_data();
    for (const api::Array& p : parts) {
        std::memcpy(dst, p.data, size_t(api::numel(p)) * sizeof(float));
        dst += api::numel(p);
    }
    return out;
}

constexpr std::pair<const char*, nemo_object_tensor> kNemoKeys[] = {
    {"distances", NEMO_DISTANCES},           {"gradients", NEMO_GRADIENTS},
    {"surface_points", NEMO_SURFACE_POINTS}, {"sample_points", NEMO_SAMPLE_POINTS},
    {"features_3d", NEMO_FEATURES_3D},       {"features_3d_updated", NEMO_FEATURES_3D_UPDATED}};

constexpr std::pair<const char*, nemo_map> kMapKeys[] = {
    {"pts3d", NEMO_MAP_PTS3D},
    {"conf", NEMO_MAP_CONF},
    {"depth_scaled", NEMO_MAP_DEPTH_SCALED},
    {"depth_scaled_conf", NEMO_MAP_DEPTH_SCALED_CONF},
    {"mask", NEMO_MAP_MASK},
    {"mask_full", NEMO_MAP_MASK_FULL}};

// {key: get(handle, which) of every handle, stacked [handles, ...]} for each (key, which).
template <class Handle, class Which, size_t N, class Get>
py::dict stacked_dict(const std::vector<Handle>& handles,
                      const std::pair<const char*, Which> (&keys)[N], Get get) {
    py::dict d;
    for (const auto& [key, which] : keys) {
        std::vector<api::Array> parts;
        for (const Handle& h : handles) parts.push_back(get(h, which));
        d[key] = stacked(shape_vec(parts[0], {py::ssize_t(handles.size())}), parts);
    }
    return d;
}

// NeMOs (one per batch row) as the official dict, arrays [b, n, ...], with what our .nemo
// files record beside them.
py::dict nemo_dict(const std::vector<api::Nemo>& nemos) {
    py::dict d = stacked_dict(nemos, kNemoKeys,
                              [](const api::Nemo& n, nemo_object_tensor w) { return n.tensor(w); });
    const api::NemoInfo info = nemos.front().info();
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

// One NeMO's array `key` of a dict: [1, n, c] or [n, c].
FloatArray nemo_field(const py::dict& d, const char* key) {
    if (!d.contains(key)) throw py::value_error(std::string("NeMO: no key `") + key + "`");
    FloatArray a = float_array(d[key], key);
    if (!(a.ndim() == 2 || (a.ndim() == 3 && a.shape(0) == 1)))
        throw py::value_error(std::string("NeMO: `") + key +
                              "` must hold one object, [1, n, c] or [n, c], but got shape " +
                              shape_of(a));
    return a;
}

// d[key] is there and not None.
bool given(const py::dict& d, const char* key) { return d.contains(key) && !d[key].is_none(); }

// One NeMO from a dict of nemo_dict()'s form (the library copies the arrays).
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
    if (d.contains("mesh_to_nemo") && !d["mesh_to_nemo"].is_none()) {
        const py::dict m = d["mesh_to_nemo"];
        const auto R = m["R"].cast<std::vector<float>>();
        const auto t = m["t"].cast<std::vector<float>>();
        if (R.size() != 9 || t.size() != 3)
            throw py::value_error("NeMO: mesh_to_nemo needs R of 9 and t of 3 values");
        api::Similarity s{};
        std::copy(R.begin(), R.end(), s.rotation);
        std::copy(t.begin(), t.end(), s.translation);
        s.scale = m["scale"].cast<float>();
        nemo.set_mesh_to_nemo(&s);
    }
    return nemo;
}

// A device argument (a string or torch.device): None or the CPU.
void check_device(py::handle device) {
    if (!device.is_none() && py::str(device).cast<std::string>() != "cpu")
        throw py::value_error("nemo_cpp runs on the CPU; device " + py::str(device).cast<std::string>() +
                              " is not available");
}

nemo_precision parse_precision(const std::string& p) {
    if (p != "f32" && p != "bf16")
        throw py::value_error("precision must be \"f32\" or \"bf16\", got \"" + p + "\"");
    return p == "bf16" ? NEMO_PRECISION_BF16 : NEMO_PRECISION_F32;
}

// A loaded model and what it says of itself.
struct Model {
    api::Model model;
    api::ModelInfo info;
};

py::dict encode_images(const Model& m, py::handle images, py::handle sample_points,
                       std::optional<uint64_t> seed) {
    const FloatArray imgs = images_5d(images);
    const int64_t b = imgs.shape(0), t = imgs.shape(1), h = imgs.shape(3), w = imgs.shape(4);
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
                                  shape_of(*points) + " for images " + shape_of(imgs));
    }
    const uint64_t base = seed ? *seed : std::random_device{}();
    std::vector<api::Nemo> nemos;
    {
        py::gil_scoped_release release;
        std::vector<float> pixels;
        for (int64_t i = 0; i < b; ++i) {
            const auto templates = images_hwc(imgs.data() + i * t * 3 * h * w, t, h, w, pixels);
            const int64_t n = points ? points->shape(1) : 0;
            nemos.push_back(m.model.encode(
                templates, points ? api::EncodeOptions::points({points->data() + i * n * 3, size_t(n * 3)})
                                  : api::EncodeOptions::random(count, base + uint64_t(i))));
        }
    }
    return nemo_dict(nemos);
}

py::array_t<float> point_encoder(const Model& m, py::handle points) {
    const FloatArray p = float_array(points, "points");
    if (p.ndim() < 2 || p.ndim() > 3 || p.shape(p.ndim() - 1) != 3)
        throw py::value_error("'points' must have shape [b, n, 3] or [n, 3], but got shape " +
                              shape_of(p));
    std::vector<float> out;
    {
        py::gil_scoped_release release;
        out = m.model.point_encoder({p.data(), size_t(p.size())});
    }
    std::vector<py::ssize_t> shape(p.shape(), p.shape() + p.ndim());
    shape.back() = py::ssize_t(m.info.width);
    py::array_t<float> a(shape);
    std::memcpy(a.mutable_data(), out.data(), out.size() * sizeof(float));
    return a;
}

// Decoded maps of every batch row (row i: its t queries) as the official dict:
// pts3d [b, t, S, S, 3], the others [b, t, S, S].
py::dict maps_dict(const std::vector<api::Outputs>& rows) {
    return stacked_dict(rows, kMapKeys, [](const api::Outputs& o, nemo_map w) { return o.map(w); });
}

// A NeMO of features_3d_updated alone (what the official decoder takes): the encoding
// model is this one, the other arrays are zeros and the template count 1, which decoding
// does not read (nemo_object_create checks them all).
api::Nemo features_nemo(const Model& m, const float* features, int64_t n, int64_t d) {
    const std::vector<float> zeros(size_t(n * std::max<int64_t>(d, 3)), 0.0f);
    nemo_object_arrays arrays;
    nemo_object_arrays_init(&arrays);
    arrays.num_points = n;
    arrays.width = d;
    for (auto& p : arrays.data) p = zeros.data();
    arrays.data[NEMO_FEATURES_3D_UPDATED] = features;
    arrays.model_identity = m.info.identity.c_str();
    arrays.image_size = int(m.info.image_size);
    arrays.num_templates = 1;
    return api::Nemo::create(arrays);
}

py::dict decode_images(const Model& m, py::handle images, py::handle features, bool force) {
    const FloatArray imgs = images_5d(images);
    const int64_t b = imgs.shape(0), t = imgs.shape(1), h = imgs.shape(3), w = imgs.shape(4);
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
    std::vector<api::Outputs> rows;
    {
        py::gil_scoped_release release;
        if (f) {
            const int64_t n = f->shape(f->ndim() - 2), d = f->shape(f->ndim() - 1);
            for (int64_t i = 0; i < b; ++i) nemos.push_back(features_nemo(m, f->data() + i * n * d, n, d));
        }
        std::vector<float> pixels;
        for (int64_t i = 0; i < b; ++i) {
            const auto queries = images_hwc(imgs.data() + i * t * 3 * h * w, t, h, w, pixels);
            rows.push_back(m.model.decode(nemos[size_t(i)], queries, force));
        }
    }
    return maps_dict(rows);
}

// PnP on every decoded crop (b * t of them), as the official _pnp_pose_estimation: crop k
// was cut along scene_bboxes[k] (square, x0, y0, x1, y1) from an image of the camera
// intrinsic[k] (3x3); one box or camera may serve every crop.
std::vector<api::Pose> estimate_poses(const Model&, py::dict xyz_results, py::handle scene_bboxes,
                                      py::handle intrinsic, double conf_threshold,
                                      double nemo_scale_factor, double confidence, int iterations,
                                      double reprojection_error, double min_inlier_ratio,
                                      bool verbose) {
    for (const char* key : {"pts3d", "conf"})
        if (!xyz_results.contains(key))
            throw py::value_error(std::string("xyz_results: no key `") + key + "`");
    const FloatArray pts = float_array(xyz_results["pts3d"], "pts3d");
    const FloatArray conf = float_array(xyz_results["conf"], "conf");
    if (pts.ndim() != 5 || pts.shape(4) != 3 || conf.ndim() != 4 ||
        !std::equal(conf.shape(), conf.shape() + 4, pts.shape()) || pts.shape(2) != pts.shape(3))
        throw py::value_error("xyz_results: pts3d must be [b, t, S, S, 3] and conf [b, t, S, S], got " +
                              shape_of(pts) + " and " + shape_of(conf));
    const int64_t crops = pts.shape(0) * pts.shape(1), S = pts.shape(2);
    const FloatArray boxes = float_array(scene_bboxes, "scene_bboxes", true);
    const FloatArray K = float_array(intrinsic, "intrinsic", true);
    if (boxes.size() != 4 * crops && boxes.size() != 4)
        throw py::value_error("scene_bboxes: one box (x0, y0, x1, y1) per crop (" +
                              std::to_string(crops) + ") expected, got shape " + shape_of(boxes));
    if (K.size() != 9 * crops && K.size() != 9)
        throw py::value_error("intrinsic: one 3x3 matrix per crop (" + std::to_string(crops) +
                              ") expected, got shape " + shape_of(K));
    api::PoseParams params;
    params.conf_threshold = conf_threshold;
    params.nemo_scale = nemo_scale_factor;
    params.ransac_confidence = confidence;
    params.ransac_iterations = iterations;
    params.reprojection_error = reprojection_error;
    params.min_inlier_ratio = min_inlier_ratio;
    std::vector<api::Pose> poses;
    for (int64_t k = 0; k < crops; ++k) {
        const float* bx = boxes.data() + (boxes.size() == 4 ? 0 : 4 * k);
        const float* c = K.data() + (K.size() == 9 ? 0 : 9 * k);
        if (c[1] != 0 || c[3] != 0 || c[6] != 0 || c[7] != 0 || c[8] != 1)
            throw py::value_error("intrinsic " + std::to_string(k) +
                                  ": expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]");
        const api::Intrinsics intr{c[0], c[4], c[2], c[5]};
        const api::Box box{bx[0], bx[1], bx[2], bx[3]};
        py::gil_scoped_release release;
        poses.push_back(api::estimate_pose(pts.data() + k * S * S * 3, conf.data() + k * S * S, S,
                                           box, intr, params));
    }
    if (verbose)
        for (size_t k = 0; k < poses.size(); ++k)
            py::print("PnP for image", k, ":",
                      poses[k].ok ? "inlier ratio " + std::to_string(poses[k].inlier_ratio)
                                  : std::string(poses[k].reason));
    return poses;
}

py::object pose_matrix(const api::Pose& p) {
    if (!p.ok) return py::none();
    py::array_t<double> a({4, 4});
    std::memcpy(a.mutable_data(), p.T, sizeof(p.T));
    return a;
}

// One image as the library takes it: [3, H, W] or [1, 3, H, W] (load_image's form).
struct OneImage {
    std::vector<float> pixels;
    api::Image image{};
};
OneImage one_image(py::handle obj, const char* what) {
    const FloatArray a = float_array(obj, what);
    if (!((a.ndim() == 3 && a.shape(0) == 3) || (a.ndim() == 4 && a.shape(0) == 1 && a.shape(1) == 3)))
        throw py::value_error(std::string(what) + " must have shape [3, H, W] or [1, 3, H, W], but got shape " +
                              shape_of(a));
    OneImage o;
    o.image = images_hwc(a.data(), 1, a.shape(a.ndim() - 2), a.shape(a.ndim() - 1), o.pixels)[0];
    return o;
}

// crops [n, 3, H, W] -> n images over `pixels`.
std::vector<api::Image> crop_images(py::handle obj, std::vector<float>& pixels) {
    const FloatArray a = float_array(obj, "crops");
    if (a.ndim() != 4 || a.shape(1) != 3 || a.shape(0) < 1)
        throw py::value_error("'crops' must have shape [n, 3, H, W], but got shape " + shape_of(a));
    return images_hwc(a.data(), a.shape(0), a.shape(2), a.shape(3), pixels);
}

// Maps of one Outputs as a dict of [rows, S, S(, 3)] arrays.
py::dict rows_dict(const api::Outputs& o) {
    py::dict d;
    for (const auto& [key, which] : kMapKeys) {
        const api::Array a = o.map(which);
        d[key] = stacked(shape_vec(a), {a});
    }
    return d;
}

py::array_t<float> copied(const api::Array& a) { return stacked(shape_vec(a), {a}); }

py::dict box_dict(const api::Box& b) {
    py::dict d;
    d["x0"] = b.x0;
    d["y0"] = b.y0;
    d["x1"] = b.x1;
    d["y1"] = b.y1;
    return d;
}

// A stream: NeMOs whose K/V are projected once, decoded against frame after frame.
struct Stream {
    api::Stream stream;
};

// A detection (detection_poses takes it back with the same NeMO and image).
struct Detection {
    api::Detection detection;
};

// ---- images: the official loaders ------------------------------------------------------

// load_image's crop: None (the whole image), "centre" or a box (x0, y0, side).
api::OfficialOptions official_crop(py::handle crop) {
    if (crop.is_none()) return {};
    if (py::isinstance<py::str>(crop)) {
        if (crop.cast<std::string>() != "centre")
            throw py::value_error("crop: None, \"centre\" or a box (x0, y0, side), got \"" +
                                  crop.cast<std::string>() + "\"");
        return api::OfficialOptions::centre();
    }
    const auto box = crop.cast<std::vector<int64_t>>();
    if (box.size() != 3)
        throw py::value_error("crop: a box is (x0, y0, side), got " + std::to_string(box.size()) + " values");
    return api::OfficialOptions::box(box[0], box[1], box[2]);
}

// The library's RGB [H, W, 3] as the official [1, 3, H, W], normalized as torchvision's
// Normalize ((v - mean) / std in float) if asked.
py::array_t<float> official_tensor(const api::LoadedImage& image, bool normalize) {
    constexpr float kMean[3] = {0.485f, 0.456f, 0.406f}, kStd[3] = {0.229f, 0.224f, 0.225f};
    const int64_t plane = image.height() * image.width();
    py::array_t<float> out({int64_t(1), int64_t(3), image.height(), image.width()});
    float* dst = out.mutable_data();
    const float* rgb = image.data();
    for (int c = 0; c < 3; ++c)
        for (int64_t p = 0; p < plane; ++p) {
            const float v = rgb[p * 3 + c];
            dst[c * plane + p] = normalize ? (v - kMean[c]) / kStd[c] : v;
        }
    return out;
}

// ---- reconstruction, ICP with depth, alignment, depth and sample-point files --------------
// (bind_refine adds them to the module and to Model; api/refine.cpp is what they call.)

// obj as exactly n float64 values (boxes, intrinsics, poses: not rounded to float32).
std::vector<double> doubles(py::handle obj, const char* what, py::ssize_t n) {
    const py::array_t<double, py::array::c_style | py::array::forcecast> a =
        py::module_::import("numpy").attr("asarray")(obj, "float64");
    if (a.size() != n)
        throw py::value_error(std::string(what) + ": " + std::to_string(n) +
                              " numbers expected, got shape " + shape_of(a));
    return {a.data(), a.data() + n};
}

api::Intrinsics intrinsics_3x3(py::handle obj) {
    const std::vector<double> c = doubles(obj, "intrinsic", 9);
    if (c[1] != 0 || c[3] != 0 || c[6] != 0 || c[7] != 0 || c[8] != 1)
        throw py::value_error("intrinsic: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]");
    return {c[0], c[4], c[2], c[5]};
}

api::Box box_of(py::handle obj, const char* what) {
    const std::vector<double> b = doubles(obj, what, 4);
    return {b[0], b[1], b[2], b[3]};
}

py::array_t<double> matrix(const double* values, py::ssize_t rows, py::ssize_t cols) {
    py::array_t<double> a({rows, cols});
    std::memcpy(a.mutable_data(), values, size_t(rows * cols) * sizeof(double));
    return a;
}

// The model's PnP defaults, with the given conf threshold and NeMO scale.
api::PoseParams pose_params_of(const Model& m, std::optional<double> conf_threshold,
                               double nemo_scale) {
    api::PoseParams p = m.model.pose_params();
    if (conf_threshold) p.conf_threshold = *conf_threshold;
    p.nemo_scale = nemo_scale;
    return p;
}

// The keys of `nemo pose --depth`'s "icp" entry, the refined "T" beside them.
py::dict icp_dict(const api::IcpResult& r) {
    py::dict d;
    d["ok"] = r.ok != 0;
    d["T"] = matrix(r.T, 4, 4);
    d["scale"] = r.scale;
    d["inlier_rmse"] = r.inlier_rmse;
    d["inliers"] = r.inliers;
    d["correspondences"] = r.correspondences;
    d["depth_points"] = r.target_points;
    d["iterations"] = r.iterations;
    d["reason"] = std::string(r.reason);
    return d;
}

py::dict reconstruct(const Model& m, const py::dict& nemo, const py::sequence& views,
                     py::object boxes, py::object intrinsic, std::optional<double> conf_threshold,
                     double nemo_scale, int min_points, double min_inlier_ratio, bool force) {
    std::vector<OneImage> imgs;
    for (const py::handle v : views) imgs.push_back(one_image(v, "views[i]"));
    if (imgs.empty()) throw py::value_error("reconstruct: no views given");
    std::vector<api::Image> images;
    for (const OneImage& o : imgs) images.push_back(o.image);
    std::vector<api::Box> bx;
    if (!boxes.is_none()) {
        const std::vector<double> b = doubles(boxes, "boxes", py::ssize_t(4 * imgs.size()));
        for (size_t i = 0; i < imgs.size(); ++i) bx.push_back({b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]});
    }
    std::optional<api::Intrinsics> K;
    if (!intrinsic.is_none()) K = intrinsics_3x3(intrinsic);
    api::PoseParams params = pose_params_of(m, conf_threshold, nemo_scale);
    params.min_points = min_points;
    params.min_inlier_ratio = min_inlier_ratio;
    const api::Nemo obj = nemo_from_dict(nemo);
    api::Reconstruction rec;
    {
        py::gil_scoped_release release;
        rec = m.model.reconstruct(obj, images, bx, K ? &*K : nullptr, &params, force);
    }
    py::dict d;
    const api::Array xyz = rec.points();
    const std::vector<py::ssize_t> shape{py::ssize_t(xyz.shape[0]), 3};
    py::array_t<float> points(shape);
    if (xyz.shape[0]) std::memcpy(points.mutable_data(), xyz.data, size_t(xyz.shape[0] * 3) * sizeof(float));
    d["points"] = points;
    py::array_t<uint8_t> rgb(shape);
    const std::span<const uint8_t> c = rec.colors();
    if (!c.empty()) std::memcpy(rgb.mutable_data(), c.data(), c.size());
    d["colors"] = rgb;
    py::list vs;
    for (size_t i = 0; i < rec.views(); ++i) {
        const api::Reconstruction::View v = rec.view(i);
        py::dict e;
        e["pose"] = py::cast(v.pose);
        e["points"] = v.points;
        vs.append(e);
    }
    d["views"] = vs;
    return d;
}

py::dict refine_pose(const Model& m, py::handle pose, const py::dict& maps, py::handle box,
                     py::handle intrinsic, py::handle depth, py::object nemo,
                     std::optional<double> conf_threshold, double nemo_scale, bool rigid) {
    for (const char* key : {"pts3d", "conf", "mask"})
        if (!maps.contains(key)) throw py::value_error(std::string("maps: no key `") + key + "`");
    const FloatArray pts = float_array(maps["pts3d"], "pts3d"), conf = float_array(maps["conf"], "conf"),
                     mask = float_array(maps["mask"], "mask");
    const py::ssize_t S = pts.ndim() == 3 ? pts.shape(0) : 0;
    if (pts.ndim() != 3 || pts.shape(1) != S || pts.shape(2) != 3 || conf.ndim() != 2 ||
        conf.shape(0) != S || conf.shape(1) != S || mask.ndim() != 2 || mask.shape(0) != S ||
        mask.shape(1) != S)
        throw py::value_error("maps: one crop's pts3d [S, S, 3], conf and mask [S, S] expected, got " +
                              shape_of(pts) + ", " + shape_of(conf) + " and " + shape_of(mask));
    // A PoseResult, or a 4x4 pose to start from.
    api::Pose pnp;
    if (py::isinstance<api::Pose>(pose)) {
        pnp = pose.cast<api::Pose>();
    } else {
        const std::vector<double> T = doubles(pose, "pose", 16);
        std::copy(T.begin(), T.end(), pnp.T);
        pnp.ok = 1;
    }
    const FloatArray d = float_array(depth, "depth");
    if (d.ndim() != 2) throw py::value_error("depth must be [H, W] metres, got shape " + shape_of(d));
    api::IcpParams icp;
    icp.estimate_scale = !rigid;
    icp.source = nemo.is_none() ? NEMO_ICP_SOURCE_POINTMAP : NEMO_ICP_SOURCE_NEMO;
    FloatArray points;
    if (!nemo.is_none()) points = nemo_field(nemo.cast<py::dict>(), "surface_points");
    const api::PoseParams params = pose_params_of(m, conf_threshold, nemo_scale);
    const api::Box b = box_of(box, "box");
    const api::Intrinsics K = intrinsics_3x3(intrinsic);
    const nemo_depth dv{d.data(), d.shape(0), d.shape(1)};
    const std::span<const float> src = nemo.is_none() ? std::span<const float>()
                                                      : std::span(points.data(), size_t(points.size()));
    api::IcpResult r;
    {
        py::gil_scoped_release release;
        r = api::refine_pose(pts.data(), conf.data(), mask.data(), S, b, K, pnp, dv, src, params, icp);
    }
    return icp_dict(r);
}

py::dict align_poses(py::handle T_est, py::handle T_gt, int k, int iterations, double learning_rate,
                     double huber_delta, double translation_divisor) {
    const py::array est = py::module_::import("numpy").attr("asarray")(T_est);
    if (est.ndim() != 3 || est.shape(1) != 4 || est.shape(2) != 4)
        throw py::value_error("T_est must be [n, 4, 4], got shape " + shape_of(est));
    const py::ssize_t n = est.shape(0);
    const std::vector<double> e = doubles(T_est, "T_est", 16 * n), g = doubles(T_gt, "T_gt", 16 * n);
    api::AlignParams p;
    p.k = k;
    p.iterations = iterations;
    p.learning_rate = learning_rate;
    p.huber_delta = huber_delta;
    p.translation_divisor = translation_divisor;
    api::Alignment a;
    {
        py::gil_scoped_release release;
        a = api::align_poses(e, g, p);
    }
    py::dict d;
    d["scale"] = a.scale;
    d["r"] = matrix(a.r, 1, 3).attr("reshape")(3);
    d["R"] = matrix(a.R, 3, 3);
    d["t"] = matrix(a.t, 1, 3).attr("reshape")(3);
    d["loss"] = a.loss;
    d["used"] = a.used;
    return d;
}

py::array_t<double> apply_alignment(const py::dict& alignment, py::handle T_est) {
    api::Alignment a;
    for (const char* key : {"scale", "R", "t"})
        if (!alignment.contains(key)) throw py::value_error(std::string("alignment: no key `") + key + "`");
    a.scale = alignment["scale"].cast<double>();
    const std::vector<double> R = doubles(alignment["R"], "alignment R", 9), t = doubles(alignment["t"], "alignment t", 3);
    std::copy(R.begin(), R.end(), a.R);
    std::copy(t.begin(), t.end(), a.t);
    std::array<double, 16> T;
    const std::vector<double> e = doubles(T_est, "T_est", 16);
    std::copy(e.begin(), e.end(), T.begin());
    const std::array<double, 16> out = api::apply_alignment(a, T);
    return matrix(out.data(), 4, 4);
}

void bind_refine(py::module_& m) {
    auto model = py::reinterpret_borrow<py::class_<Model>>(m.attr("Model"));
    model.def("reconstruct", &reconstruct, py::arg("nemo"), py::arg("views"), py::arg("boxes") = py::none(),
              py::arg("intrinsic") = py::none(), py::arg("conf_threshold") = py::none(),
              py::arg("nemo_scale") = 1.0, py::arg("min_points") = 256, py::arg("min_inlier_ratio") = 0.3,
              py::arg("force") = false,
              "nemo reconstruct: views (each [3, H, W], any size, the model's preprocessing) decoded "
              "against the NeMO; their confident pixels, coloured by the crop the model saw, fused in "
              "the NeMO frame. With intrinsic (3x3) each view's camera pose by PnP, cut along "
              "boxes [n, 4] (default: the preprocessing crop). Returns points [n, 3], colors [n, 3] "
              "uint8 and views [{pose, points}].");
    model.def("refine_pose", &refine_pose, py::arg("pose"), py::arg("maps"), py::arg("box"),
              py::arg("intrinsic"), py::arg("depth"), py::arg("nemo") = py::none(),
              py::arg("conf_threshold") = py::none(), py::arg("nemo_scale") = 1.0, py::arg("rigid") = false,
              "nemo pose --depth: a PoseResult (or a 4x4 pose) of one crop (maps: its pts3d [S, S, 3], conf, mask "
              "[S, S]; box: the square box it was cut along) refined by point-to-plane ICP against "
              "depth [H, W] (metres) inside its mask; source: the NeMO dict's surface points, or "
              "without nemo the confident pointmap pixels. Returns the icp entry's keys and T.");
    m.def("align_poses", &align_poses, py::arg("T_est"), py::arg("T_gt"), py::arg("k") = 5,
          py::arg("iterations") = 3000, py::arg("learning_rate") = 1e-2, py::arg("huber_delta") = 1.0,
          py::arg("translation_divisor") = 10.0,
          "The paper's Algorithm 1: T_est, T_gt [n, 4, 4] object-to-camera poses of the same "
          "templates -> {scale, r, R, t, loss, used}");
    m.def("apply_alignment", &apply_alignment, py::arg("alignment"), py::arg("T_est"),
          "An estimate [4, 4] corrected by align_poses' result: [R_est R, s (R_est t + t_est)]");
    m.def(
        "axis_angle_to_rotation",
        [](py::handle r) {
            const std::vector<double> v = doubles(r, "r", 3);
            const std::array<double, 9> R = api::axis_angle_to_rotation({v[0], v[1], v[2]});
            return matrix(R.data(), 3, 3);
        },
        py::arg("r"), "Rodrigues: axis-angle (radians) -> [3, 3] rotation");
    m.def(
        "load_depth",
        [](const std::string& path, double scale) {
            api::DepthImage d;
            {
                py::gil_scoped_release release;
                d = file_op([&] { return api::load_depth(path, scale); });
            }
            py::array_t<float> out(std::vector<py::ssize_t>{d.height, d.width});
            std::memcpy(out.mutable_data(), d.values.data(), d.values.size() * sizeof(float));
            return out;
        },
        py::arg("path"), py::arg("scale") = 0.001,
        "A 16-bit depth PNG as [H, W] float32 raw * scale (metres per unit; 0 = no measurement)");
    m.def(
        "load_sample_points",
        [](const std::string& path) {
            const std::vector<float> p = file_op([&] { return api::load_sample_points(path); });
            py::array_t<float> out(std::vector<py::ssize_t>{py::ssize_t(p.size() / 3), 3});
            if (!p.empty()) std::memcpy(out.mutable_data(), p.data(), p.size() * sizeof(float));
            return out;
        },
        py::arg("path"), "sample_points [n, 3] of a safetensors file (nemo encode --points)");
    m.def(
        "file_fingerprint",
        [](const std::string& path) {
            py::gil_scoped_release release;
            return file_op([&] { return api::file_fingerprint(path); });
        },
        py::arg("path"), "A safetensors file's fingerprint (16 hex digits; reads the whole file)");
}

}  // namespace

void bind_cli_jobs(py::module_& m);  // cli_jobs.cpp

PYBIND11_MODULE(_core, m) {
    m.doc() = "nemo.cpp: the NeMO engine as a Python module (see nemo_cpp's docstring)";
    py::register_exception<FileError>(m, "FileError", PyExc_OSError);
    py::register_exception_translator([](std::exception_ptr p) {
        try {
            if (p) std::rethrow_exception(p);
        } catch (const api::Error& e) {
            PyObject* type = PyExc_ValueError;  // NEMO_ERROR_ARGUMENT, NEMO_ERROR_FAILED
            if (e.status() == NEMO_ERROR_OUT_OF_MEMORY) type = PyExc_MemoryError;
            if (e.status() == NEMO_ERROR_UNSUPPORTED) type = PyExc_NotImplementedError;
            if (e.status() == NEMO_ERROR_INTERNAL) type = PyExc_RuntimeError;
            PyErr_SetString(type, e.what());
        }
    });

#ifdef NEMO_PYTHON_CLI_JOBS
    bind_cli_jobs(m);
#endif

    py::class_<api::Pose>(m, "PoseResult",
                          "One crop's PnP: ok, T (4x4 or None), inlier_ratio, valid_points, "
                          "inliers, reason (why not ok)")
        .def_property_readonly("ok", [](const api::Pose& p) { return p.ok != 0; })
        .def_property_readonly("T", &pose_matrix)
        .def_readonly("inlier_ratio", &api::Pose::inlier_ratio)
        .def_readonly("valid_points", &api::Pose::valid_points)
        .def_readonly("inliers", &api::Pose::inliers)
        .def_property_readonly("reason", [](const api::Pose& p) { return std::string(p.reason); })
        .def("__repr__", [](const api::Pose& p) {
            return p.ok ? "PoseResult(ok, inlier_ratio=" + std::to_string(p.inlier_ratio) + ")"
                        : "PoseResult(failed: " + std::string(p.reason) + ")";
        });

    py::class_<Model>(m, "Model",
                      "A loaded weights file. Methods may be called from several threads at "
                      "once; the GIL is released while the engine runs.")
        .def_static(
            "from_checkpoint",
            [](const std::string& path, const std::string& precision, std::optional<int> threads,
               py::object device) {
                check_device(device);
                if (threads && *threads < 1)
                    throw py::value_error("threads must be at least 1, got " + std::to_string(*threads));
                const api::LoadOptions options(parse_precision(precision), threads.value_or(0));
                py::gil_scoped_release release;
                api::Model model = file_op([&] { return api::Model::load(path, options); });
                api::ModelInfo info = model.info();
                return Model{std::move(model), std::move(info)};
            },
            py::arg("path"), py::arg("precision") = "f32", py::arg("threads") = py::none(),
            py::arg("device") = py::none(),
            "Loads a weights file (.safetensors, converted or pre-packed). precision: \"f32\" "
            "(PyTorch's results) or \"bf16\". threads: this model's thread count (all cores "
            "without).")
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
        .def(
            "detect",
            [](const Model& m, const py::dict& nemo, py::handle image, std::vector<int> window_divisors,
               int stride_divisor, int batch_size, double mask_threshold, int min_area,
               bool drop_border, bool force) {
                api::DetectParams p;
                if (window_divisors.empty() || window_divisors.size() > NEMO_MAX_WINDOW_DIVISORS)
                    throw py::value_error("window_divisors: 1 to " +
                                          std::to_string(NEMO_MAX_WINDOW_DIVISORS) + " values");
                std::copy(window_divisors.begin(), window_divisors.end(), p.window_divisors);
                p.num_window_divisors = int(window_divisors.size());
                p.stride_divisor = stride_divisor;
                p.batch_size = batch_size;
                p.mask_threshold = mask_threshold;
                p.min_area = min_area;
                p.drop_border = drop_border;
                const api::Nemo obj = nemo_from_dict(nemo);
                const OneImage img = one_image(image, "image");
                py::gil_scoped_release release;
                return Detection{m.model.detect(obj, img.image, p, force)};
            },
            py::arg("nemo"), py::arg("image"), py::arg("window_divisors") = std::vector<int>{1, 2},
            py::arg("stride_divisor") = 3, py::arg("batch_size") = 8, py::arg("mask_threshold") = 0.5,
            py::arg("min_area") = 1024, py::arg("drop_border") = true, py::arg("force") = false,
            "Every instance of the NeMO's object in image [3, H, W] (sliding windows, fused): a Detection")
        .def(
            "detection_poses",
            [](const Model& m, const py::dict& nemo, py::handle image, const Detection& det,
               py::handle intrinsic, std::optional<double> conf_threshold, bool force) {
                const FloatArray K = float_array(intrinsic, "intrinsic", true);
                if (K.size() != 9) throw py::value_error("intrinsic: a 3x3 matrix, got shape " + shape_of(K));
                const float* c = K.data();
                const api::Intrinsics intr{c[0], c[4], c[2], c[5]};
                api::PoseParams params = m.model.pose_params();
                if (conf_threshold) params.conf_threshold = *conf_threshold;
                const api::Nemo obj = nemo_from_dict(nemo);
                const OneImage img = one_image(image, "image");
                py::gil_scoped_release release;
                return m.model.detection_poses(obj, img.image, det.detection, intr, params, force);
            },
            py::arg("nemo"), py::arg("image"), py::arg("detection"), py::arg("intrinsic"),
            py::arg("conf_threshold") = py::none(), py::arg("force") = false,
            "A PoseResult per detected instance (its pose_box cropped, decoded, PnP; the "
            "model's confidence threshold unless given)")
        .def(
            "transform",
            [](const Model& m, const py::dict& nemo, py::handle rotation, py::handle translation,
               float scale, bool force) {
                const FloatArray R = float_array(rotation, "rotation", true);
                const FloatArray t = float_array(translation, "translation", true);
                if (R.size() != 9 || t.size() != 3)
                    throw py::value_error("transform: rotation 3x3 and translation 3 expected, got " +
                                          shape_of(R) + " and " + shape_of(t));
                api::Similarity T{};
                std::copy(R.data(), R.data() + 9, T.rotation);
                std::copy(t.data(), t.data() + 3, T.translation);
                T.scale = scale;
                const api::Nemo obj = nemo_from_dict(nemo);
                std::vector<api::Nemo> out;
                {
                    py::gil_scoped_release release;
                    out.push_back(m.model.transform(obj, T, force));
                }
                return nemo_dict(out);
            },
            py::arg("nemo"), py::arg("rotation"), py::arg("translation"), py::arg("scale") = 1.0f,
            py::arg("force") = false,
            "The NeMO moved by p -> scale * R p + t (nemo transform): gradients rotated, distances "
            "scaled, features_3d_updated recomputed")
        .def(
            "concat",
            [](const Model& m, const std::vector<py::dict>& nemos, bool force) {
                std::vector<api::Nemo> objs;
                for (const py::dict& d : nemos) objs.push_back(nemo_from_dict(d));
                std::vector<const api::Nemo*> ptrs;
                for (const api::Nemo& n : objs) ptrs.push_back(&n);
                std::vector<api::Nemo> out;
                {
                    py::gil_scoped_release release;
                    out.push_back(m.model.concat(ptrs, force));
                }
                return nemo_dict(out);
            },
            py::arg("nemos"), py::arg("force") = false,
            "The union of NeMOs of one object and anchor, in order (nemo merge)")
        .def("eval", [](py::object self) { return self; }, "No-op (inference only), as nn.Module.eval")
        .def_property_readonly("input_size", [](const Model& m) { return m.info.image_size; })
        .def_property_readonly("image_size", [](const Model& m) { return m.info.image_size; })
        .def_property_readonly("width", [](const Model& m) { return m.info.width; })
        .def_property_readonly("identity", [](const Model& m) { return m.info.identity; })
        .def_property_readonly("path", [](const Model& m) { return m.info.path; })
        .def_property_readonly("precision", [](const Model& m) {
            return m.info.precision == NEMO_PRECISION_BF16 ? "bf16" : "f32";
        });
    bind_refine(m);

    py::class_<Detection>(m, "Detection",
                          "model.detect's result: the fused maps and the instances by score")
        .def("__len__", [](const Detection& d) { return d.detection.size(); })
        .def_property_readonly("maps", [](const Detection& d) {
            py::dict out;
            out["amodal_conf"] = copied(d.detection.map(NEMO_DETECTION_AMODAL_CONF));
            out["modal_conf"] = copied(d.detection.map(NEMO_DETECTION_MODAL_CONF));
            out["amodal_mask"] = copied(d.detection.map(NEMO_DETECTION_AMODAL_MASK));
            out["modal_mask"] = copied(d.detection.map(NEMO_DETECTION_MODAL_MASK));
            return out;
        })
        .def_property_readonly("instances", [](const Detection& d) {
            py::list out;
            for (size_t i = 0; i < d.detection.size(); ++i) {
                const api::Instance in = d.detection.instance(i);
                py::dict e;
                e["box"] = box_dict(in.box);
                e["pose_box"] = box_dict(in.pose_box);
                e["area"] = in.area;
                e["score"] = in.score;
                e["amodal"] = copied(in.amodal);
                e["modal"] = copied(in.modal);
                out.append(e);
            }
            return out;
        });

    py::class_<Stream>(m, "Stream",
                       "NeMOs (dicts) whose K/V are projected once, then decoded against frame "
                       "after frame; maps come back as [rows, S, S(, 3)]")
        .def(py::init([](const Model& model, const std::vector<py::dict>& nemos, bool force) {
                 std::vector<api::Nemo> objs;
                 for (const py::dict& d : nemos) objs.push_back(nemo_from_dict(d));
                 std::vector<const api::Nemo*> ptrs;
                 for (const api::Nemo& n : objs) ptrs.push_back(&n);
                 py::gil_scoped_release release;
                 return Stream{api::Stream(model.model, ptrs, force)};
             }),
             py::arg("model"), py::arg("nemos"), py::arg("force") = false)
        .def(
            "decode",
            [](const Stream& s, py::handle crops, std::optional<std::vector<int64_t>> nemo_of) {
                std::vector<float> pixels;
                const auto images = crop_images(crops, pixels);
                api::Outputs out;
                {
                    py::gil_scoped_release release;
                    out = s.stream.decode(images, nemo_of ? std::span<const int64_t>(*nemo_of)
                                                          : std::span<const int64_t>());
                }
                return rows_dict(out);
            },
            py::arg("crops"), py::arg("nemo_of") = py::none(),
            "crops [n, 3, H, W]: one crop against every NeMO (row k = NeMO k), one crop per "
            "NeMO (row k), or crop i against NeMO nemo_of[i] (row i)")
        .def(
            "decode_with",
            [](const Stream& s, int64_t k, py::handle crops) {
                std::vector<float> pixels;
                const auto images = crop_images(crops, pixels);
                api::Outputs out;
                {
                    py::gil_scoped_release release;
                    out = s.stream.decode_with(k, images);
                }
                return rows_dict(out);
            },
            py::arg("k"), py::arg("crops"), "crops [n, 3, H, W] against NeMO k alone, row i = crop i");

    m.def(
        "load_nemo",
        [](const std::string& path) {
            std::vector<api::Nemo> nemo;
            {
                py::gil_scoped_release release;
                nemo.push_back(file_op([&] { return api::Nemo::load(path); }));
            }
            py::dict d = nemo_dict(nemo);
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
            const api::Nemo nemo = nemo_from_dict(nemo_data);
            py::gil_scoped_release release;
            file_op([&] { nemo.save(path); });
        },
        py::arg("nemo_data"), py::arg("out_path"),
        "Writes one NeMO (a dict of encode_images' form, batch 1) as a .nemo file, atomically.");
    // ---- images: the official loaders (nemolib.utils load_image, image_to_tensor) ----------
    m.def(
        "load_image",
        [](const std::string& path, std::optional<int64_t> size, py::object device, bool normalize,
           py::object crop) {
            check_device(device);
            if (!size && !crop.is_none())
                throw py::value_error("load_image: crop needs a size (the side it is resized to)");
            const api::OfficialOptions options = official_crop(crop);
            float* rgb = nullptr;
            int64_t h = 0, w = 0;
            {
                py::gil_scoped_release release;
                file_op([&] {
                    if (!size) return api::check(nemo_image_load(path.c_str(), &rgb, &h, &w));
                    api::check(nemo_image_load_official(path.c_str(), *size, &options, &rgb));
                    h = w = *size;
                });
            }
            const api::LoadedImage image(rgb, h, w);
            return official_tensor(image, normalize);
        },
        py::arg("path"), py::arg("size") = 224, py::arg("device") = py::none(),
        py::arg("normalize") = false, py::kw_only(), py::arg("crop") = py::none(),
        "A PNG/JPEG/BMP file as the official load_image gives it: [1, 3, size, size] float32 in "
        "[0, 1], Pillow's bicubic resize of the 8-bit image (pass size=model.image_size for the "
        "official numbers); normalize: ImageNet mean/std as the official option. size=None: the "
        "file's own size, not resized (detection, the model's own transform). crop: None (the "
        "whole image, stretched), \"centre\" (center_crop's square first, as a camera frame), or "
        "a box (x0, y0, side) in pixels, black outside the image.");
    m.def(
        "image_to_tensor",
        [](py::handle img, int64_t size, py::object device, bool normalize, py::object crop) {
            check_device(device);
            const api::OfficialOptions options = official_crop(crop);
            const py::array a = py::module_::import("numpy").attr("asarray")(img);
            if (a.ndim() != 3 || a.shape(2) != 3)
                throw py::value_error("image_to_tensor: an RGB image [H, W, 3] expected, got shape " +
                                      shape_of(a));
            if (!a.dtype().is(py::dtype::of<uint8_t>()))
                throw py::value_error("image_to_tensor: 8-bit pixels (uint8) expected, got dtype " +
                                      py::str(a.dtype()).cast<std::string>());
            const auto px = py::array_t<uint8_t, py::array::c_style | py::array::forcecast>::ensure(a);
            api::LoadedImage image;
            {
                py::gil_scoped_release release;
                image = api::official_image(px.data(), px.shape(0), px.shape(1), size, options);
            }
            return official_tensor(image, normalize);
        },
        py::arg("img"), py::arg("size") = 224, py::arg("device") = py::none(),
        py::arg("normalize") = false, py::kw_only(), py::arg("crop") = py::none(),
        "8-bit RGB pixels [H, W, 3] (a frame; a PIL RGB image) as the official image_to_tensor "
        "gives them: [1, 3, size, size] float32, Pillow's bicubic resize. crop as load_image's.");
}
