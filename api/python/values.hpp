#pragma once
// One parser per kind of value the module takes (images, boxes, intrinsics, poses,
// similarities, devices, precisions), each with its checks, used wherever that kind is an
// argument. The library checks the numbers themselves (finite, in range) and names them.
#include "arrays.hpp"

#include <optional>

namespace nemo_py {

// Channels-first float images, checked with the GIL held; hwc() converts them to the
// library's RGB [H, W, 3] and reads the array alone, so it may run without the GIL.
struct ImageArray {
    enum Form {
        One,    // [3, H, W] or [1, 3, H, W] (load_image's form)
        Crops,  // [n, 3, H, W]
        Batch   // [b, t, C, H, W], the official check, then C = 3 and b, t >= 1
    };
    ImageArray(py::handle obj, const char* what, Form form);

    FloatArray array;
    int64_t count = 0, height = 0, width = 0;  // count: over all leading dimensions

    // Images [first, first + n) over `pixels` (resized to fit).
    std::vector<api::Image> hwc(int64_t first, int64_t n, std::vector<float>& pixels) const;
    // The one image of a One.
    api::Image one(std::vector<float>& pixels) const { return hwc(0, 1, pixels)[0]; }
};

// A box (x0, y0, x1, y1) in pixels.
api::Box box(py::handle obj, const char* what);
// `count` boxes ([count, 4] in any shape), one per `item` ("crop", "view"), or one for all
// when `shared` allows it.
std::vector<api::Box> boxes(py::handle obj, const char* what, int64_t count, bool shared, const char* item);

// A 3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
api::Intrinsics intrinsics(py::handle obj, const char* what);
// `count` of them ([count, 3, 3] in any shape), one per `item`, or one for all.
std::vector<api::Intrinsics> intrinsics(py::handle obj, const char* what, int64_t count, const char* item);

// A pose to start from: a PoseResult as it is, or a 4x4 object-to-camera matrix (ok).
api::Pose pose(py::handle obj, const char* what);
// Poses [n, 4, 4], n from the shape: 16 n values, row-major.
std::vector<double> poses(py::handle obj, const char* what);

// p -> scale * R p + t from a 3x3 rotation and 3 translation values.
api::Similarity similarity(py::handle rotation, py::handle translation, float scale, const char* what);

// A device argument (a string or torch.device): None or the CPU.
void check_device(py::handle device);
// "f32", "bf16" or "int8".
nemo_precision precision(const std::string& name);

}  // namespace nemo_py
