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
//   Pose pose = out.pose(0, box, K, model.pose_params()); // pose.ok, pose.T
//
// Images (Image = nemo_image) are RGB float [H, W, 3] in [0, 1], borrowed for the call;
// arrays the handles own are returned as Array views (valid while the handle lives).
#include <nemo/nemo.h>

#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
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

// Number of floats of an Array.
inline int64_t numel(const Array& a) {
    int64_t n = 1;
    for (int i = 0; i < a.rank; ++i) n *= a.shape[i];
    return a.data ? n : 0;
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

struct ModelInfo {
    int64_t image_size = 0, token_grid = 0, width = 0;  // S, g, d
    nemo_precision precision = NEMO_PRECISION_F32;
    int threads = 0;
    std::string path, identity, config_json, conf_mode;
    double conf_min = 0, conf_max = 0;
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
    void set_mesh_to_nemo(const Similarity* s) { check(nemo_object_set_mesh_to_nemo(h_, s)); }
};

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
    void set_threads(int threads) { check(nemo_model_set_threads(h_, threads)); }
    ModelInfo info() const {
        nemo_model_info i;
        nemo_model_info_init(&i);
        check(nemo_model_get_info(h_, &i));
        return {i.image_size, i.token_grid, i.width, i.precision, i.threads, i.path,
                i.identity, i.config_json, i.conf_mode, i.conf_min, i.conf_max};
    }

    // Templates of any size, the first the anchor.
    Nemo encode(std::span<const Image> templates, const EncodeOptions& options) const {
        nemo_object* o = nullptr;
        check(nemo_model_encode(h_, templates.data(), templates.size(), &options, &o));
        return Nemo(o);
    }
    // Every query against every NeMO: row k * queries.size() + q.
    Outputs decode(std::span<const Nemo* const> nemos, std::span<const Image> queries,
                   bool force = false) const {
        const auto hs = detail::handles(nemos);
        nemo_outputs* o = nullptr;
        check(nemo_model_decode(h_, hs.data(), hs.size(), queries.data(), queries.size(), force,
                                &o));
        return Outputs(o);
    }
    Outputs decode(const Nemo& nemo, std::span<const Image> queries, bool force = false) const {
        const Nemo* one = &nemo;
        return decode(std::span<const Nemo* const>(&one, 1), queries, force);
    }

    // point_encoder(points [n, 3]) -> [n, d].
    std::vector<float> point_encoder(std::span<const float> points) const {
        std::vector<float> out(points.size() / 3 * size_t(info().width));
        check(nemo_model_point_encoder(h_, points.data(), int64_t(points.size() / 3), out.data()));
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
        nemo_outputs* o = nullptr;
        check(nemo_model_detection_poses(h_, nemo.get(), &image, detection.get(), &K, &params,
                                         force, poses.data(), maps ? &o : nullptr));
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

// NeMOs projected once, decoded against frame after frame.
class Stream : public Handle<nemo_stream, nemo_stream_free> {
public:
    using Handle::Handle;
    Stream(const Model& model, std::span<const Nemo* const> nemos, bool force = false) {
        const auto hs = detail::handles(nemos);
        check(nemo_stream_create(model.get(), hs.data(), hs.size(), force, &h_));
    }
    // See nemo_stream_decode; nemo_of empty = NULL.
    Outputs decode(std::span<const Image> crops, std::span<const int64_t> nemo_of = {}) const {
        nemo_outputs* o = nullptr;
        check(nemo_stream_decode(h_, crops.data(), crops.size(),
                                 nemo_of.empty() ? nullptr : nemo_of.data(), &o));
        return Outputs(o);
    }
    Outputs decode_with(int64_t k, std::span<const Image> crops) const {
        nemo_outputs* o = nullptr;
        check(nemo_stream_decode_with(h_, k, crops.data(), crops.size(), &o));
        return Outputs(o);
    }
};

// ---- stream timings (a frame's decode by stage) ----

struct StreamTimings : nemo_stream_timings {
    StreamTimings() { nemo_stream_timings_init(this); }
};
// Stream::decode that also fills `timings` (milliseconds by stage).
inline Outputs decode_timed(const Stream& stream, std::span<const Image> crops,
                            std::span<const int64_t> nemo_of, StreamTimings& timings) {
    nemo_outputs* o = nullptr;
    check(nemo_stream_decode_timed(stream.get(), crops.data(), crops.size(),
                                   nemo_of.empty() ? nullptr : nemo_of.data(), &timings, &o));
    return Outputs(o);
}

}  // namespace nemo::api
