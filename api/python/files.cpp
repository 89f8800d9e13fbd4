// Files: NeMOs, images (the official loaders, nemolib.utils load_image and image_to_tensor),
// depth images, sample points, fingerprints.
#include "arrays.hpp"
#include "errors.hpp"
#include "model.hpp"
#include "nemos.hpp"
#include "values.hpp"

#include <pybind11/stl.h>

#include <optional>

namespace nemo_py {

namespace {

py::dict load_nemo(const std::string& path) {
    std::vector<api::Nemo> nemo;
    {
        py::gil_scoped_release release;
        nemo.push_back(file_op([&] { return api::Nemo::load(path); }));
    }
    py::dict d = nemo_dict(std::move(nemo));
    d["scale_factor"] = py::none();
    return d;
}

void save_nemo(const py::dict& nemo_data, const std::string& path) {
    if (nemo_data.contains("scale_factor") && !nemo_data["scale_factor"].is_none())
        throw py::value_error("save_nemo: a .nemo file keeps no scale_factor; pass it to "
                              "pnp as nemo_scale_factor");
    const api::Nemo nemo = nemo_from_dict(nemo_data);
    py::gil_scoped_release release;
    file_op([&] { nemo.save(path); });
}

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

// The library's RGB [H, W, 3] as the official [1, 3, H, W] (a new array: the planes are
// reordered), normalized as torchvision's Normalize ((v - mean) / std in float) if asked.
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

py::array_t<float> load_image(const std::string& path, std::optional<int64_t> size, py::object device,
                              bool normalize, py::object crop) {
    check_device(device);
    if (!size && !crop.is_none())
        throw py::value_error("load_image: crop needs a size (the side it is resized to)");
    const api::OfficialOptions options = official_crop(crop);
    api::LoadedImage image;
    {
        py::gil_scoped_release release;
        image = file_op([&] { return size ? api::official_image(path, *size, options) : api::LoadedImage::load(path); });
    }
    return official_tensor(image, normalize);
}

py::array_t<float> image_to_tensor(py::handle img, int64_t size, py::object device, bool normalize,
                                   py::object crop) {
    check_device(device);
    const api::OfficialOptions options = official_crop(crop);
    const py::array a = py::module_::import("numpy").attr("asarray")(img);
    if (a.ndim() != 3 || a.shape(2) != 3)
        throw py::value_error("image_to_tensor: an RGB image [H, W, 3] expected, got shape " + shape_of(a));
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
}

// floats the library allocated (nemo_free) as an array [shape] that owns them.
py::array_t<float> owned_floats(float* p, const Shape& shape) {
    const py::capsule base(p, [](void* q) { nemo_free(q); });
    return view(p, shape, base, true);
}

py::array_t<float> load_depth(const std::string& path, double scale) {
    float* p = nullptr;
    int64_t h = 0, w = 0;
    {
        py::gil_scoped_release release;
        file_op([&] { api::check(nemo_depth_load(path.c_str(), scale, &p, &h, &w)); });
    }
    return owned_floats(p, {h, w});
}

py::array_t<float> load_sample_points(const std::string& path) {
    float* p = nullptr;
    int64_t n = 0;
    file_op([&] { api::check(nemo_sample_points_load(path.c_str(), &p, &n)); });
    return owned_floats(p, {n, 3});
}

std::string file_fingerprint(const std::string& path) {
    py::gil_scoped_release release;
    return file_op([&] { return api::file_fingerprint(path); });
}

}  // namespace

void bind_files(py::module_& m) {
    m.def("load_nemo", &load_nemo, py::arg("path"), "A .nemo file as encode_images' dict ([1, n, ...] arrays).");
    m.def("save_nemo", &save_nemo, py::arg("nemo_data"), py::arg("out_path"),
          "Writes one NeMO (a dict of encode_images' form, batch 1) as a .nemo file, atomically.");
    m.def("load_image", &load_image, py::arg("path"), py::arg("size") = 224, py::arg("device") = py::none(),
          py::arg("normalize") = false, py::kw_only(), py::arg("crop") = py::none(),
          "A PNG/JPEG/BMP file as the official load_image gives it: [1, 3, size, size] float32 in "
          "[0, 1], Pillow's bicubic resize of the 8-bit image (pass size=model.image_size for the "
          "official numbers); normalize: ImageNet mean/std as the official option. size=None: the "
          "file's own size, not resized (detection, the model's own transform). crop: None (the "
          "whole image, stretched), \"centre\" (center_crop's square first, as a camera frame), or "
          "a box (x0, y0, side) in pixels, black outside the image.");
    m.def("image_to_tensor", &image_to_tensor, py::arg("img"), py::arg("size") = 224,
          py::arg("device") = py::none(), py::arg("normalize") = false, py::kw_only(),
          py::arg("crop") = py::none(),
          "8-bit RGB pixels [H, W, 3] (a frame; a PIL RGB image) as the official image_to_tensor "
          "gives them: [1, 3, size, size] float32, Pillow's bicubic resize. crop as load_image's.");
    m.def("load_depth", &load_depth, py::arg("path"), py::arg("scale") = 0.001,
          "A 16-bit depth PNG as [H, W] float32 raw * scale (metres per unit; 0 = no measurement)");
    m.def("load_sample_points", &load_sample_points, py::arg("path"),
          "sample_points [n, 3] of a safetensors file (nemo encode --points)");
    m.def("file_fingerprint", &file_fingerprint, py::arg("path"),
          "A safetensors file's fingerprint (16 hex digits; reads the whole file)");
}

}  // namespace nemo_py
