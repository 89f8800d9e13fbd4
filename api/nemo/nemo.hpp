#pragma once
// nemo.cpp's C++ face (C++20): RAII types over the C API of <nemo/nemo.h>, all inline, so
// what crosses into the library is the C ABI alone. Failures throw nemo::api::Error (the
// status and nemo_last_error()'s message); the exception is thrown here, in the caller's
// code, never inside the library.
//
//   using namespace nemo::api;
//   Model model = Model::load("model.safetensors");
//   Nemo obj = model.encode(templates, EncodeOptions::random(1500, /*seed=*/0));
//   Outputs out = model.decode(obj, queries);            // out.map(NEMO_MAP_PTS3D), ...
//   Stream stream(model, nemos);  Outputs frame = stream.decode(crops);  // K/V projected once
//   Pose pose = out.pose(0, box, K, model.pose_params()); // pose.ok, pose.T
//
// Images (Image = nemo_image) are RGB float [H, W, 3] in [0, 1], borrowed for the call;
// arrays the handles own are returned as Array views (valid while the handle lives).
#include <nemo/nemo.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace nemo::api {

using Image = nemo_image;
using Intrinsics = nemo_intrinsics;
using Box = nemo_box;
using Similarity = nemo_similarity;
using Array = nemo_array;

class Error : public std::runtime_error {
public:
    Error(nemo_status status, const char* message) : std::runtime_error(message), status_(status) {}
    nemo_status status() const { return status_; }

private:
    nemo_status status_;
};

// Throws Error unless s is NEMO_OK.
inline void check(nemo_status s) {
    if (s != NEMO_OK) throw Error(s, nemo_last_error());
}

inline std::string version() { return nemo_version(); }

// Where the library's messages go (nemo_log_set); nullptr: stderr.
inline void set_log(nemo_log_callback callback, void* user = nullptr) { nemo_log_set(callback, user); }

// Number of floats of an Array.
inline int64_t numel(const Array& a) {
    int64_t n = 1;
    for (int i = 0; i < a.rank; ++i) n *= a.shape[i];
    return a.data ? n : 0;
}

namespace detail {
// Takes ownership of floats the library allocated (nemo_free).
inline std::vector<float> take(float* p, size_t n) {
    const std::unique_ptr<float, void (*)(void*)> owned(p, nemo_free);
    return std::vector<float>(p, p + n);
}
}  // namespace detail

// A depth image in metres, owned; depth() is the view the library takes.
struct DepthImage {
    std::vector<float> values;  // [height, width]
    int64_t height = 0, width = 0;
    nemo_depth depth() const { return {values.data(), height, width}; }
};
// A 16-bit depth PNG as raw * scale (metres per unit).
inline DepthImage load_depth(const std::string& path, double scale) {
    float* p = nullptr;
    DepthImage d;
    check(nemo_depth_load(path.c_str(), scale, &p, &d.height, &d.width));
    d.values = detail::take(p, size_t(d.height * d.width));
    return d;
}
// The "sample_points" [n, 3] of a safetensors file, flat.
inline std::vector<float> load_sample_points(const std::string& path) {
    float* p = nullptr;
    int64_t n = 0;
    check(nemo_sample_points_load(path.c_str(), &p, &n));
    return detail::take(p, size_t(n * 3));
}
// A safetensors file's fingerprint (16 hex digits).
inline std::string file_fingerprint(const std::string& path) {
    char buf[NEMO_FINGERPRINT_SIZE];
    check(nemo_file_fingerprint(path.c_str(), buf, sizeof buf));
    return buf;
}

// A safetensors file's header: metadata, tensors, and a weights file's description.
class File {
public:
    static File open(const std::string& path) {
        File f;
        check(nemo_file_open(path.c_str(), &f.h_));
        return f;
    }
    File() = default;
    File(File&& o) noexcept : h_(std::exchange(o.h_, nullptr)) {}
    File& operator=(File&& o) noexcept {
        if (this != &o) {
            nemo_file_free(h_);
            h_ = std::exchange(o.h_, nullptr);
        }
        return *this;
    }
    ~File() { nemo_file_free(h_); }
    // The value of `key`, or `fallback` when the file has none.
    std::string metadata(const std::string& key, const std::string& fallback = "") const {
        const char* v = nemo_file_metadata(h_, key.c_str());
        return v ? v : fallback;
    }
    bool has_metadata(const std::string& key) const { return nemo_file_metadata(h_, key.c_str()) != nullptr; }
    size_t tensors() const { return nemo_file_tensor_count(h_); }
    nemo_tensor_info tensor(size_t i) const {
        nemo_tensor_info t;
        nemo_tensor_info_init(&t);
        check(nemo_file_tensor(h_, i, &t));
        return t;
    }
    // What a weights file says of its model, by key (nemo_file_model_value).
    std::string model_value(const std::string& key) const {
        const char* v = nullptr;
        check(nemo_file_model_value(h_, key.c_str(), &v));
        return v;
    }

private:
    nemo_file* h_ = nullptr;
};

// The precisions by the names the command line and Python use, in nemo_precision's order.
inline constexpr std::array<std::string_view, 3> kPrecisionNames = {"f32", "bf16", "int8"};
inline constexpr const char* kPrecisionChoices = "f32, bf16 or int8";  // for messages
// "f32", "bf16" or "int8"; "default" for NEMO_PRECISION_DEFAULT or another value.
inline std::string_view precision_name(nemo_precision p) {
    return p >= 0 && size_t(p) < kPrecisionNames.size() ? kPrecisionNames[size_t(p)] : "default";
}
// The precision a name in kPrecisionNames means; none for another name.
inline std::optional<nemo_precision> precision_named(std::string_view name) {
    const auto it = std::find(kPrecisionNames.begin(), kPrecisionNames.end(), name);
    if (it == kPrecisionNames.end()) return std::nullopt;
    return nemo_precision(it - kPrecisionNames.begin());
}

// The C structs, filled with their defaults by construction.
struct LoadOptions : nemo_load_options {
    LoadOptions() { nemo_load_options_init(this); }
    LoadOptions(nemo_precision p, int threads_ = 0) : LoadOptions() {
        precision = p;
        threads = threads_;
    }
};
struct EncodeOptions : nemo_encode_options {
    EncodeOptions() { nemo_encode_options_init(this); }
    // n points uniform in [-1, 1]^3 from `seed`.
    static EncodeOptions random(int64_t n, uint64_t seed = 0) {
        EncodeOptions o;
        o.num_points = n;
        o.seed = seed;
        return o;
    }
    // Given sample points [n, 3] (borrowed for the call).
    static EncodeOptions points(std::span<const float> xyz) {
        EncodeOptions o;
        o.sample_points = xyz.data();
        o.num_sample_points = int64_t(xyz.size() / 3);
        return o;
    }
};
struct DecodeTimings : nemo_decode_timings {
    DecodeTimings() { nemo_decode_timings_init(this); }
};
// nemo_decode_options; what it points to is borrowed until the decode returns.
struct DecodeOptions : nemo_decode_options {
    DecodeOptions() { nemo_decode_options_init(this); }
    static DecodeOptions forced(bool force_ = true) {
        DecodeOptions o;
        o.force = force_;
        return o;
    }
    // Query i against NeMO nemo_of_[i] alone (one index per query); empty: every NeMO.
    DecodeOptions& pair(std::span<const int64_t> nemo_of_) {
        nemo_of = nemo_of_.empty() ? nullptr : nemo_of_.data();
        return *this;
    }
    DecodeOptions& time(DecodeTimings& t) {
        timings = &t;
        return *this;
    }
};
struct PoseParams : nemo_pose_params {
    PoseParams() { nemo_pose_params_init(this); }
};
struct Pose : nemo_pose {
    Pose() { nemo_pose_init(this); }
};
struct DetectParams : nemo_detect_params {
    DetectParams() { nemo_detect_params_init(this); }
};
struct Instance : nemo_instance {
    Instance() { nemo_instance_init(this); }
};

struct IcpParams : nemo_icp_params {
    IcpParams() { nemo_icp_params_init(this); }
};
struct IcpResult : nemo_icp_result {
    IcpResult() { nemo_icp_result_init(this); }
};
struct AlignParams : nemo_align_params {
    AlignParams() { nemo_align_params_init(this); }
};
struct Alignment : nemo_alignment {
    Alignment() { nemo_alignment_init(this); }
    std::vector<int> used;  // the templates fitted
};

struct ModelInfo {
    int64_t image_size = 0, token_grid = 0, width = 0;  // S, g, d
    nemo_precision precision = NEMO_PRECISION_F32;
    int threads = 0;
    std::string path, identity, config_json, conf_mode;
    double conf_min = 0, conf_max = 0;
    int64_t patch = 0, vit_width = 0;  // P, D
};

struct NemoInfo {
    int64_t num_points = 0, width = 0;
    int num_templates = 0, image_size = 0;
    std::string model_identity;
    bool has_mesh_to_nemo = false;
    Similarity mesh_to_nemo{};
};

// Owns one handle of the C API; move-only.
template <class T, void (*Free)(T*)>
class Handle {
public:
    Handle() = default;
    explicit Handle(T* h) : h_(h) {}
    Handle(Handle&& o) noexcept : h_(std::exchange(o.h_, nullptr)) {}
    Handle& operator=(Handle&& o) noexcept {
        if (this != &o) {
            Free(h_);
            h_ = std::exchange(o.h_, nullptr);
        }
        return *this;
    }
    Handle(const Handle&) = delete;
    Handle& operator=(const Handle&) = delete;
    ~Handle() { Free(h_); }

    T* get() const { return h_; }
    explicit operator bool() const { return h_ != nullptr; }

protected:
    T* h_ = nullptr;
};

// An RGB float image [H, W, 3] in [0, 1] the library allocated; image() borrows it.
class LoadedImage : public Handle<void, nemo_free> {
public:
    LoadedImage() = default;
    LoadedImage(float* rgb, int64_t height, int64_t width) : Handle(rgb), height_(height), width_(width) {}
    // A PNG, JPEG or BMP file at its own size.
    static LoadedImage load(const std::string& path) {
        float* rgb = nullptr;
        int64_t h = 0, w = 0;
        check(nemo_image_load(path.c_str(), &rgb, &h, &w));
        return {rgb, h, w};
    }
    const float* data() const { return static_cast<const float*>(h_); }
    int64_t height() const { return height_; }
    int64_t width() const { return width_; }
    Image image() const { return {data(), height_, width_}; }

private:
    int64_t height_ = 0, width_ = 0;
};

// How the official loaders cut the image before the resize (nemo_official_crop).
struct OfficialOptions : nemo_official_options {
    OfficialOptions() { nemo_official_options_init(this); }
    static OfficialOptions centre() {
        OfficialOptions o;
        o.crop = NEMO_OFFICIAL_CENTRE;
        return o;
    }
    static OfficialOptions box(int64_t x0, int64_t y0, int64_t side) {
        OfficialOptions o;
        o.crop = NEMO_OFFICIAL_BOX;
        o.box_x0 = x0;
        o.box_y0 = y0;
        o.box_side = side;
        return o;
    }
};

// The official package's side x side model input of a file (nemo_image_load_official) ...
inline LoadedImage official_image(const std::string& path, int64_t side,
                                  const OfficialOptions& options = {}) {
    float* rgb = nullptr;
    check(nemo_image_load_official(path.c_str(), side, &options, &rgb));
    return {rgb, side, side};
}
// ... or of 8-bit RGB pixels [height, width, 3] (nemo_image_official).
inline LoadedImage official_image(const uint8_t* pixels, int64_t height, int64_t width, int64_t side,
                                  const OfficialOptions& options = {}) {
    float* rgb = nullptr;
    check(nemo_image_official(pixels, height, width, side, &options, &rgb));
    return {rgb, side, side};
}

namespace detail {
inline nemo_pose_options pose_options(const nemo_intrinsics* K, const nemo_pose_params* params,
                                      bool force) {
    nemo_pose_options o;
    nemo_pose_options_init(&o);
    o.K = K;
    o.params = params;
    o.force = force;
    return o;
}
// What both refine_pose forms pass besides the maps and source points (borrowed).
inline nemo_refine_input refine_input(const Box& box, const Intrinsics& K, const nemo_pose& pnp,
                                      const nemo_depth& depth, const nemo_pose_params& params,
                                      const nemo_icp_params& icp) {
    nemo_refine_input in;
    nemo_refine_input_init(&in);
    in.box = box;
    in.K = K;
    in.pnp = &pnp;
    in.depth = depth;
    in.params = &params;
    in.icp = &icp;
    return in;
}
}  // namespace detail

// Decoded maps: row k * Q + q for NeMO k and query q; maps [rows, S, S(, 3)].
class Outputs : public Handle<nemo_outputs, nemo_outputs_free> {
public:
    using Handle::Handle;
    static Outputs load(const std::string& path) {
        nemo_outputs* o = nullptr;
        check(nemo_outputs_load(path.c_str(), &o));
        return Outputs(o);
    }
    void save(const std::string& path) const { check(nemo_outputs_save(h_, path.c_str())); }
    int64_t rows() const { return size().first; }
    int64_t side() const { return size().second; }
    Array map(nemo_map which) const {
        Array a{};
        check(nemo_outputs_get(h_, which, &a));
        return a;
    }
    // The PnP defaults of the confidence mode these maps were decoded with.
    PoseParams pose_params() const {
        PoseParams p;
        check(nemo_outputs_pose_params(h_, &p));
        return p;
    }
    // PnP on one row; box: the square crop box it was decoded from. Not found: ok = 0.
    Pose pose(int64_t row, const Box& box, const Intrinsics& K, const PoseParams& params) const {
        Pose p;
        check(nemo_outputs_pose(h_, row, &box, &K, &params, &p));
        return p;
    }

    // ICP with depth of a PnP pose of one row (see nemo_outputs_refine_pose); nemo: the
    // NeMO the row was decoded with, for the NeMO source (nullptr with the pointmap source).
    IcpResult refine_pose(int64_t row, const Box& box, const Intrinsics& K, const Pose& pnp,
                          const nemo_depth& depth, const nemo_object* nemo,
                          const PoseParams& params, const IcpParams& icp = {}) const {
        nemo_refine_input in = detail::refine_input(box, K, pnp, depth, params, icp);
        in.nemo = nemo;
        IcpResult r;
        check(nemo_outputs_refine_pose(h_, row, &in, &r));
        return r;
    }

private:
    std::pair<int64_t, int64_t> size() const {
        int64_t r = 0, s = 0;
        check(nemo_outputs_size(h_, &r, &s));
        return {r, s};
    }
};

// A NeMO: six arrays, the encoding model's identity, template count and image size.
class Nemo : public Handle<nemo_object, nemo_object_free> {
public:
    using Handle::Handle;
    static Nemo load(const std::string& path) {
        nemo_object* o = nullptr;
        check(nemo_object_load(path.c_str(), &o));
        return Nemo(o);
    }
    // From arrays (copied); see nemo_object_arrays.
    static Nemo create(const nemo_object_arrays& arrays) {
        nemo_object* o = nullptr;
        check(nemo_object_create(&arrays, &o));
        return Nemo(o);
    }
    void save(const std::string& path) const { check(nemo_object_save(h_, path.c_str())); }
    Array tensor(nemo_object_tensor which) const {
        Array a{};
        check(nemo_object_get(h_, which, &a));
        return a;
    }
    NemoInfo info() const {
        nemo_object_info i;
        nemo_object_info_init(&i);
        check(nemo_object_get_info(h_, &i));
        return {i.num_points, i.width, i.num_templates, i.image_size, i.model_identity,
                i.has_mesh_to_nemo != 0, i.mesh_to_nemo};
    }
    int64_t num_points() const { return info().num_points; }
    // The mesh-to-camera pose of T (see nemo_object_mesh_pose).
    std::array<double, 16> mesh_pose(const std::array<double, 16>& T) const {
        std::array<double, 16> out{};
        check(nemo_object_mesh_pose(h_, T.data(), out.data()));
        return out;
    }
    void set_mesh_to_nemo(const Similarity* s) { check(nemo_object_set_mesh_to_nemo(h_, s)); }
};

// The number of windows detect() decodes for a height x width image.
inline size_t detect_window_count(int64_t height, int64_t width, const DetectParams& params = {}) {
    size_t n = 0;
    check(nemo_detect_window_count(height, width, &params, &n));
    return n;
}

// Detection result: fused maps [H, W] and instances by descending score.
class Detection : public Handle<nemo_detection, nemo_detection_free> {
public:
    using Handle::Handle;
    Array map(nemo_detection_map which) const {
        Array a{};
        check(nemo_detection_get(h_, which, &a));
        return a;
    }
    size_t size() const { return nemo_detection_count(h_); }
    Instance instance(size_t i) const {
        Instance in;
        check(nemo_detection_instance(h_, i, &in));
        return in;
    }
};

// A fused point cloud in the NeMO frame and each view's camera pose.
class Reconstruction : public Handle<nemo_reconstruction, nemo_reconstruction_free> {
public:
    using Handle::Handle;
    Array points() const {  // [n, 3]
        Array a{};
        check(nemo_reconstruction_points(h_, &a, nullptr));
        return a;
    }
    std::span<const uint8_t> colors() const {  // [n, 3] bytes
        Array a{};
        const uint8_t* rgb = nullptr;
        check(nemo_reconstruction_points(h_, &a, &rgb));
        return {rgb, size_t(a.shape[0] * 3)};
    }
    size_t views() const { return nemo_reconstruction_view_count(h_); }
    struct View {
        Pose pose;           // not ok without intrinsics
        int64_t points = 0;  // points this view added
    };
    View view(size_t i) const {
        View v;
        check(nemo_reconstruction_view(h_, i, &v.pose, &v.points));
        return v;
    }
};

namespace detail {
inline std::vector<const nemo_object*> handles(std::span<const Nemo* const> nemos) {
    std::vector<const nemo_object*> v;
    for (const Nemo* n : nemos) v.push_back(n ? n->get() : nullptr);
    return v;
}
}  // namespace detail

// Loaded weights. Every method is const except set_threads and may run on several threads
// at once.
class Model : public Handle<nemo_model, nemo_model_free> {
public:
    using Handle::Handle;
    static Model load(const std::string& path, const LoadOptions& options = {}) {
        nemo_model* m = nullptr;
        check(nemo_model_load(path.c_str(), &options, &m));
        return Model(m);
    }
    // A pre-packed copy of the weights file `path` (nemo_model_pack).
    static void pack(const std::string& path, const std::string& out_path,
                     const LoadOptions& options = {}) {
        check(nemo_model_pack(path.c_str(), &options, out_path.c_str()));
    }
    void set_threads(int threads) { check(nemo_model_set_threads(h_, threads)); }
    ModelInfo info() const {
        nemo_model_info i;
        nemo_model_info_init(&i);
        check(nemo_model_get_info(h_, &i));
        return {i.image_size, i.token_grid, i.width, i.precision, i.threads, i.path,
                i.identity, i.config_json, i.conf_mode, i.conf_min, i.conf_max, i.patch, i.vit_width};
    }

    // Templates of any size, the first the anchor.
    Nemo encode(std::span<const Image> templates, const EncodeOptions& options) const {
        nemo_object* o = nullptr;
        check(nemo_model_encode(h_, templates.data(), templates.size(), &options, &o));
        return Nemo(o);
    }
    // Queries against NeMOs (nemo_decode): every query against every NeMO, row
    // k * queries.size() + q, unless options pair them.
    Outputs decode(std::span<const Nemo* const> nemos, std::span<const Image> queries,
                   const DecodeOptions& options = {}) const {
        const auto hs = detail::handles(nemos);
        nemo_outputs* o = nullptr;
        check(nemo_decode(h_, hs.data(), hs.size(), queries.data(), queries.size(), &options, &o));
        return Outputs(o);
    }
    Outputs decode(const Nemo& nemo, std::span<const Image> queries,
                   const DecodeOptions& options = {}) const {
        const Nemo* one = &nemo;
        return decode(std::span<const Nemo* const>(&one, 1), queries, options);
    }

    // point_encoder(points [n, 3]) -> [n, d].
    std::vector<float> point_encoder(std::span<const float> points) const {
        std::vector<float> out(points.size() / 3 * size_t(info().width));
        check(nemo_model_point_encoder(h_, points.data(), int64_t(points.size() / 3), out.data()));
        return out;
    }
    // The ViT's tokens of preprocessed images [count, side, side, 3] -> [count, g, g, D] flat
    // (nemo_model_vit_tokens).
    std::vector<float> vit_tokens(std::span<const float> images, int64_t side) const {
        const ModelInfo i = info();
        const int64_t count = side > 0 ? int64_t(images.size()) / (side * side * 3) : 0;
        if (side < 1 || size_t(count * side * side * 3) != images.size())
            throw Error(NEMO_ERROR_ARGUMENT, "vit_tokens: images are not [count, side, side, 3]");
        const int64_t g = i.patch > 0 ? side / i.patch : 0;
        std::vector<float> out(size_t(std::max<int64_t>(count * g * g * i.vit_width, 0)));
        check(nemo_model_vit_tokens(h_, images.data(), count, side, out.data()));
        return out;
    }
    Nemo update_nemo(const Nemo& nemo, bool force = false) const {
        nemo_object* o = nullptr;
        check(nemo_model_update_nemo(h_, nemo.get(), force, &o));
        return Nemo(o);
    }
    Nemo transform(const Nemo& nemo, const Similarity& T, bool force = false) const {
        nemo_object* o = nullptr;
        check(nemo_model_transform(h_, nemo.get(), &T, force, &o));
        return Nemo(o);
    }
    Nemo concat(std::span<const Nemo* const> nemos, bool force = false) const {
        const auto hs = detail::handles(nemos);
        nemo_object* o = nullptr;
        check(nemo_model_concat(h_, hs.data(), hs.size(), force, &o));
        return Nemo(o);
    }

    // PnP defaults for this model's confidence mode.
    PoseParams pose_params() const {
        PoseParams p;
        check(nemo_model_pose_params(h_, &p));
        return p;
    }
    // The square box preprocessing cuts from a height x width image.
    Box crop_box(int64_t height, int64_t width) const {
        Box b{};
        check(nemo_model_crop_box(h_, height, width, &b));
        return b;
    }

    // Views decoded and fused into one cloud; with K (not nullptr) each view's pose, boxes
    // (empty: the preprocessing crop) the square boxes they were cut along. params nullptr:
    // this model's defaults.
    Reconstruction reconstruct(const Nemo& nemo, std::span<const Image> views,
                               std::span<const Box> boxes = {}, const Intrinsics* K = nullptr,
                               const PoseParams* params = nullptr, bool force = false) const {
        if (!boxes.empty() && boxes.size() != views.size())
            throw Error(NEMO_ERROR_ARGUMENT, "reconstruct: one box per view, or none");
        const nemo_pose_options o = detail::pose_options(K, params, force);
        nemo_reconstruction* r = nullptr;
        check(nemo_model_reconstruct(h_, nemo.get(), views.data(), views.size(),
                                     boxes.empty() ? nullptr : boxes.data(), &o, &r));
        return Reconstruction(r);
    }

    Detection detect(const Nemo& nemo, const Image& image, const DetectParams& params = {},
                     bool force = false) const {
        nemo_detection* d = nullptr;
        check(nemo_model_detect(h_, nemo.get(), &image, &params, force, &d));
        return Detection(d);
    }
    // A pose per instance of `detection`; `maps`, if given, receives the decoded crops.
    std::vector<Pose> detection_poses(const Nemo& nemo, const Image& image,
                                      const Detection& detection, const Intrinsics& K,
                                      const PoseParams& params, bool force = false,
                                      Outputs* maps = nullptr) const {
        std::vector<Pose> poses(detection.size());
        static_assert(sizeof(Pose) == sizeof(nemo_pose));
        const nemo_pose_options po = detail::pose_options(&K, &params, force);
        nemo_outputs* o = nullptr;
        check(nemo_model_detection_poses(h_, nemo.get(), &image, detection.get(), &po, poses.data(),
                                         maps ? &o : nullptr));
        if (maps) *maps = Outputs(o);
        return poses;
    }
};

// PnP on maps given as arrays: pts3d [S, S, 3], conf [S, S].
inline Pose estimate_pose(const float* pts3d, const float* conf, int64_t side, const Box& box,
                          const Intrinsics& K, const PoseParams& params) {
    Pose p;
    check(nemo_pose_estimate(pts3d, conf, side, &box, &K, &params, &p));
    return p;
}

// ICP with depth on maps given as arrays (see nemo_pose_refine); points [n, 3] flat for the
// NeMO source, empty with the pointmap source.
inline IcpResult refine_pose(const float* pts3d, const float* conf, const float* mask,
                             int64_t side, const Box& box, const Intrinsics& K, const Pose& pnp,
                             const nemo_depth& depth, std::span<const float> points,
                             const PoseParams& params, const IcpParams& icp = {}) {
    nemo_refine_input in = detail::refine_input(box, K, pnp, depth, params, icp);
    in.points = points.empty() ? nullptr : points.data();
    in.num_points = int64_t(points.size() / 3);
    IcpResult r;
    check(nemo_pose_refine(pts3d, conf, mask, side, &in, &r));
    return r;
}

// Alignment of the NeMO frame with ground truth: poses row-major 4x4, 16 doubles each.
inline Alignment align_poses(std::span<const double> T_est, std::span<const double> T_gt,
                             const AlignParams& params = {}) {
    if (T_est.size() != T_gt.size() || T_est.size() % 16)
        throw Error(NEMO_ERROR_ARGUMENT, "align_poses: as many 4x4 estimates as ground truths");
    Alignment a;
    a.used.resize(T_est.size() / 16);
    check(nemo_align_poses(T_est.data(), T_gt.data(), T_est.size() / 16, &params, &a,
                           a.used.data()));
    a.used.resize(size_t(a.num_used));
    return a;
}
inline std::array<double, 16> apply_alignment(const Alignment& a, const std::array<double, 16>& T_est) {
    std::array<double, 16> T{};
    check(nemo_alignment_apply(&a, T_est.data(), T.data()));
    return T;
}
inline std::array<double, 9> axis_angle_to_rotation(const std::array<double, 3>& r) {
    std::array<double, 9> R{};
    check(nemo_axis_angle_to_rotation(r.data(), R.data()));
    return R;
}

// NeMOs projected once, decoded against frame after frame.
class Stream : public Handle<nemo_stream, nemo_stream_free> {
public:
    using Handle::Handle;
    Stream(const Model& model, std::span<const Nemo* const> nemos, bool force = false) {
        const auto hs = detail::handles(nemos);
        check(nemo_stream_create(model.get(), hs.data(), hs.size(), force, &h_));
    }
    // A frame's crops against the stream's NeMOs (nemo_decode with options.stream): every
    // crop against every NeMO, row k * crops.size() + i, unless options pair them.
    Outputs decode(std::span<const Image> crops, const DecodeOptions& options = {}) const {
        DecodeOptions o = options;
        o.stream = h_;
        nemo_outputs* out = nullptr;
        check(nemo_decode(nullptr, nullptr, 0, crops.data(), crops.size(), &o, &out));
        return Outputs(out);
    }
};

// ---- crops, the model's view, clouds, rotations (what a client needs beside the model) ----

// The square [x0, x0 + side) x [y0, y0 + side) of `image` in float, black outside it:
// [side, side, 3] flat (nemo_image_crop).
inline std::vector<float> crop_image(const Image& image, int64_t x0, int64_t y0, int64_t side) {
    std::vector<float> out(size_t(side > 0 ? side * side * 3 : 0));
    check(nemo_image_crop(&image, x0, y0, side, out.data()));
    return out;
}
// The S x S image the model sees of `image`: [S, S, 3] flat (nemo_model_view).
inline std::vector<float> model_view(const Model& model, const Image& image) {
    const int64_t side = model.info().image_size;
    std::vector<float> out(size_t(side * side * 3));
    check(nemo_model_view(model.get(), &image, out.data()));
    return out;
}
// Points xyz [n, 3] coloured rgb [n, 3] as a PLY file, written atomically.
inline void save_ply(const std::string& path, std::span<const float> xyz, std::span<const uint8_t> rgb,
                     bool ascii = false) {
    if (xyz.size() % 3 || rgb.size() != xyz.size())
        throw Error(NEMO_ERROR_ARGUMENT, "save_ply: xyz and rgb need 3 values per point each");
    check(nemo_points_save_ply(path.c_str(), xyz.data(), rgb.data(), int64_t(xyz.size() / 3), ascii));
}
// Throws unless R (row-major) is a rotation; the message names `what`.
inline void check_rotation(const std::array<double, 9>& R, const std::string& what) {
    check(nemo_rotation_check(R.data(), what.c_str()));
}

// ---- RGB-D tracking: the next crop from the last pose, PnP and ICP per frame ----

struct PoseBoxParams : nemo_pose_box_params {
    PoseBoxParams() { nemo_pose_box_params_init(this); }
};
struct PredictedBox : nemo_predicted_box {
    PredictedBox() { nemo_predicted_box_init(this); }
};
// The next frame's square crop box from an accepted pose (see nemo_object_pose_box).
inline PredictedBox pose_box(const Nemo& nemo, const Pose& pose, const Intrinsics& K, int64_t height,
                             int64_t width, const PoseBoxParams& params = {}) {
    PredictedBox b;
    check(nemo_object_pose_box(nemo.get(), &pose, &K, height, width, &params, &b));
    return b;
}

struct PosesTimings : nemo_poses_timings {
    PosesTimings() { nemo_poses_timings_init(this); }
};
// One frame's PnP poses and, with depth, their ICP refinements (icp empty without depth),
// and each row's milliseconds.
struct FramePoses {
    std::vector<Pose> pnp;
    std::vector<IcpResult> icp;
    std::vector<double> row_ms;
};
// See nemo_outputs_poses: rows 0 .. boxes.size() - 1 of `maps`; nemo_of empty: row k is NeMO
// k's; depth nullptr: PnP only; timings, if given, filled.
inline FramePoses frame_poses(const Outputs& maps, std::span<const Box> boxes, std::span<const Nemo* const> nemos,
                              std::span<const int64_t> nemo_of, const Intrinsics& K, const nemo_depth* depth,
                              const PoseParams& params, const IcpParams& icp = {},
                              PosesTimings* timings = nullptr) {
    const auto hs = detail::handles(nemos);
    nemo_poses_input in;
    nemo_poses_input_init(&in);
    in.boxes = boxes.data();
    in.count = boxes.size();
    in.nemos = hs.data();
    in.num_nemos = hs.size();
    in.nemo_of = nemo_of.empty() ? nullptr : nemo_of.data();
    in.K = K;
    if (depth) in.depth = *depth;
    in.params = &params;
    in.icp = &icp;
    in.timings = timings;
    FramePoses out;
    out.row_ms.resize(boxes.size());
    in.row_ms = out.row_ms.data();
    out.pnp.resize(boxes.size());
    if (depth) out.icp.resize(boxes.size());
    static_assert(sizeof(Pose) == sizeof(nemo_pose) && sizeof(IcpResult) == sizeof(nemo_icp_result));
    check(nemo_outputs_poses(maps.get(), &in, out.pnp.data(), depth ? out.icp.data() : nullptr));
    return out;
}

}  // namespace nemo::api
