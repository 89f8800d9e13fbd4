#include "values.hpp"

#include <algorithm>
#include <optional>

namespace nemo_py {

ImageArray::ImageArray(py::handle obj, const char* what, Form form) : array(float_array(obj, what)) {
    const FloatArray& a = array;
    const std::string name = what;
    if (form == One) {
        if (!((a.ndim() == 3 && a.shape(0) == 3) || (a.ndim() == 4 && a.shape(0) == 1 && a.shape(1) == 3)))
            throw py::value_error(name + " must have shape [3, H, W] or [1, 3, H, W], but got shape " +
                                  shape_of(a));
    } else if (form == Crops) {
        if (a.ndim() != 4 || a.shape(1) != 3 || a.shape(0) < 1)
            throw py::value_error("'" + name + "' must have shape [n, 3, H, W], but got shape " + shape_of(a));
    } else {
        if (a.ndim() != 5)
            throw py::value_error("'" + name + "' must have shape [b, t, C, H, W], but got shape " +
                                  shape_of(a));
        if (a.shape(2) != 3)
            throw py::value_error("'" + name + "' must have 3 (RGB) channels, but got shape " + shape_of(a));
        if (a.shape(0) < 1 || a.shape(1) < 1)
            throw py::value_error("'" + name + "' holds no image: shape " + shape_of(a));
    }
    height = a.shape(a.ndim() - 2);
    width = a.shape(a.ndim() - 1);
    count = 1;
    for (py::ssize_t i = 0; i + 3 < a.ndim(); ++i) count *= a.shape(i);
}

std::vector<api::Image> ImageArray::hwc(int64_t first, int64_t n, std::vector<float>& pixels) const {
    const int64_t plane = height * width;
    pixels.resize(size_t(n * 3 * plane));
    std::vector<api::Image> out;
    for (int64_t i = 0; i < n; ++i) {
        const float* in = array.data() + (first + i) * 3 * plane;
        float* dst = pixels.data() + i * 3 * plane;
        for (int64_t p = 0; p < plane; ++p)
            for (int c = 0; c < 3; ++c) dst[p * 3 + c] = in[c * plane + p];
        out.push_back({dst, height, width});
    }
    return out;
}

namespace {

// `count` groups of `n` values, or one group for all when `shared` (then repeated).
std::vector<double> groups(py::handle obj, const char* what, py::ssize_t n, int64_t count, bool shared,
                           const char* group, const char* item) {
    const py::array_t<double, py::array::c_style | py::array::forcecast> a =
        py::module_::import("numpy").attr("asarray")(obj, "float64");
    if (a.size() == n * count) return {a.data(), a.data() + a.size()};
    if (!shared || a.size() != n)
        throw py::value_error(std::string(what) + ": " + (shared ? "one " : "") + group +
                              (shared ? " or one" : "") + " per " + item + " (" + std::to_string(count) +
                              ") expected, got shape " + shape_of(a));
    std::vector<double> out;
    for (int64_t i = 0; i < count; ++i) out.insert(out.end(), a.data(), a.data() + n);
    return out;
}

api::Intrinsics intrinsics_of(const double* c, const std::string& what) {
    if (c[1] != 0 || c[3] != 0 || c[6] != 0 || c[7] != 0 || c[8] != 1)
        throw py::value_error(what + ": expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]");
    return {c[0], c[4], c[2], c[5]};
}

}  // namespace

api::Box box(py::handle obj, const char* what) {
    const std::vector<double> b = doubles(obj, what, 4);
    return {b[0], b[1], b[2], b[3]};
}

std::vector<api::Box> boxes(py::handle obj, const char* what, int64_t count, bool shared, const char* item) {
    const std::vector<double> b = groups(obj, what, 4, count, shared, "box (x0, y0, x1, y1)", item);
    std::vector<api::Box> out;
    for (int64_t i = 0; i < count; ++i) out.push_back({b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]});
    return out;
}

api::Intrinsics intrinsics(py::handle obj, const char* what) {
    return intrinsics_of(doubles(obj, what, 9).data(), what);
}

std::vector<api::Intrinsics> intrinsics(py::handle obj, const char* what, int64_t count, const char* item) {
    const std::vector<double> c = groups(obj, what, 9, count, true, "3x3 matrix", item);
    std::vector<api::Intrinsics> out;
    for (int64_t i = 0; i < count; ++i)
        out.push_back(intrinsics_of(c.data() + 9 * i, count == 1 ? what : what + (" " + std::to_string(i))));
    return out;
}

api::Pose pose(py::handle obj, const char* what) {
    if (py::isinstance<api::Pose>(obj)) return obj.cast<api::Pose>();
    const std::vector<double> T = doubles(obj, what, 16);
    api::Pose p;
    std::copy(T.begin(), T.end(), p.T);
    p.ok = 1;
    return p;
}

std::vector<double> poses(py::handle obj, const char* what) {
    const py::array a = py::module_::import("numpy").attr("asarray")(obj);
    if (a.ndim() != 3 || a.shape(1) != 4 || a.shape(2) != 4)
        throw py::value_error(std::string(what) + " must be [n, 4, 4], got shape " + shape_of(a));
    return doubles(a, what, a.size());
}

api::Similarity similarity(py::handle rotation, py::handle translation, float scale, const char* what) {
    const FloatArray R = float_array(rotation, "rotation", true);
    const FloatArray t = float_array(translation, "translation", true);
    if (R.size() != 9 || t.size() != 3)
        throw py::value_error(std::string(what) + ": rotation 3x3 and translation 3 expected, got " +
                              shape_of(R) + " and " + shape_of(t));
    api::Similarity s{};
    std::copy(R.data(), R.data() + 9, s.rotation);
    std::copy(t.data(), t.data() + 3, s.translation);
    s.scale = scale;
    return s;
}

void check_device(py::handle device) {
    if (!device.is_none() && py::str(device).cast<std::string>() != "cpu")
        throw py::value_error("nemo_cpp runs on the CPU; device " + py::str(device).cast<std::string>() +
                              " is not available");
}

nemo_precision precision(const std::string& name) {
    const std::optional<nemo_precision> p = api::precision_named(name);
    if (!p) throw py::value_error("precision must be \"f32\", \"bf16\" or \"int8\", got \"" + name + "\"");
    return *p;
}

}  // namespace nemo_py
