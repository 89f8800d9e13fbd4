#pragma once
// What every nemo subcommand shares: the default weights, image loading, progress and
// timing lines on stderr, JSON and safetensors outputs written atomically.
#include <filesystem>
#include <nemo/nemo.hpp>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "cli/args.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/tensor.hpp"
#include "core/timer.hpp"

namespace nemo::cli {

// Prints `usage` and the options and returns true when --help was given.
bool show_help(const Args& a, const char* usage, const std::vector<OptionSpec>& specs);
// Fails before any long computation when an output could not be written later.
void check_writable_parent(const std::string& path);

// Options every command accepts (--threads, --quiet), and --precision after --weights
// where a command has it.
std::vector<OptionSpec> with_common(std::vector<OptionSpec> specs);
// Applies --threads; returns the reporter that honours --quiet.
struct Reporter {
    bool quiet = false;
    Stopwatch total;
    void progress(const std::string& line) const;  // stderr, unless --quiet
    // The closing one-line timing summary on stderr, unless --quiet.
    void summary(const std::string& command, const std::string& detail) const;
};
Reporter start(const Args& args);

// The folder of the running nemo binary (/proc/self/exe); empty when it cannot be read.
std::filesystem::path executable_dir();
// --weights, or the bundled default model (weights/default/model.safetensors).
std::string weights_path(const Args& args);
// The precision option --`name` (f32|bf16|int8), which must be given.
nemo_precision precision_value(const Args& args, const std::string& name);
// --precision; NEMO_PRECISION_DEFAULT when absent.
nemo_precision precision_option(const Args& args);
// The --weights model through the public API (nemo/nemo.hpp) in --precision, --threads its
// thread count. Kept for the process's life: a process that runs several commands (the
// Python module's Dask workers, nemo_cpp.distributed) loads each weights file once per
// precision and threads.
const api::Model& open_model(const Args& args, const Reporter& r);
// The same in `precision` (NEMO_PRECISION_DEFAULT: f32, or a pre-packed file's).
const api::Model& open_model(const Args& args, nemo_precision precision, const Reporter& r);
// Views of images for the API (valid while the tensors live).
std::vector<api::Image> api_images(const std::vector<Tensor>& images);
// An array the API owns as a tensor, without a copy: valid while its handle lives.
Tensor tensor_of(const api::Array& a);
// Images as [H, W, 3] floats in [0, 1]; throws naming the file.
std::vector<Tensor> load_images(const std::vector<std::string>& paths);
// Images the API made as tensors, without a copy: [side, side, 3] floats, and the
// library's own buffer (official_image).
Tensor square_image(std::vector<float> rgb, int64_t side);
Tensor tensor_of(api::LoadedImage image);

// How an image becomes the model's S x S input (docs/usage.md, "How an image becomes the
// model's input"): --resize official (default) makes the official loaders' 8-bit input
// (api::official_image: a file stretched, a box or centre square cut, then Pillow's
// bicubic); --resize model hands the model the whole image or cut in float, and its own
// transform resizes the shorter side and crops the centre.
OptionSpec resize_option();
bool official_resize(const Args& args);
// Decoded images; throws naming the file.
std::vector<RgbImage> load_rgb(const std::vector<std::string>& paths);
// The model inputs of image files: the official whole-image input, or (model) the image.
std::vector<Tensor> file_inputs(const std::vector<RgbImage>& images, bool official, int64_t side);
// Frames as the model's input (reconstruct's views): the official loaders' centre square,
// or (model) the whole image.
std::vector<Tensor> frame_inputs(const std::vector<RgbImage>& images, bool official, int64_t side);
// The square box of an h x w frame that frame_inputs decodes (for PnP): the centre square,
// or (model) the one the model's transform crops.
api::Box frame_box(const api::Model& m, int64_t h, int64_t w, bool official);
// The model input of a square box of an image: the official box input, or (model) the cut
// in float.
Tensor box_crop(const RgbImage& image, const api::Box& box, bool official, int64_t side);
// The centre square of an h x w frame: offsets (h - s) / 2 and (w - s) / 2 rounded down as
// the official loaders cut it, or (model) rounded to even as torchvision's center_crop.
api::Box centre_square(int64_t h, int64_t w, bool official);

// "fx,fy,cx,cy" -> intrinsics (finite, positive focal lengths).
api::Intrinsics parse_intrinsics(const Args& args);
// "x0,y0,x1,y1" -> box (square, positive side).
api::Box parse_box(const Args& args, const std::string& name);

// A 4x4 row-major pose as nested lists.
nlohmann::json matrix_json(const double (&T)[16]);
// Pose result as the interfaces' JSON entry ("ok", "T", "inlier_ratio", ...).
nlohmann::json pose_json(const api::Pose& p);
nlohmann::json box_json(const api::Box& b);
// An ICP result's figures ("ok", "scale", "inlier_rmse", "inliers", "correspondences",
// "depth_points", "iterations", "reason" when not ok); the callers add its poses.
nlohmann::json icp_json(const api::IcpResult& r);
// A point cloud (xyz [n, 3], rgb [n, 3]) as a PLY file, binary or ASCII, written atomically.
void write_cloud(const std::string& path, const float* xyz, const uint8_t* rgb, size_t n,
                 bool ascii);
void write_json(const std::string& path, const nlohmann::json& j);
// Creates `dir` (and parents) if needed; throws naming it when it cannot.
void make_dir(const std::string& dir);
// The NeMO's surface point bounds, for drawing its 3D box.
void nemo_bounds(const api::Nemo& nemo, double scale, std::array<double, 3>& lo,
                 std::array<double, 3>& hi);

}  // namespace nemo::cli
