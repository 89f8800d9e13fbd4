// The C API (api/nemo/nemo.h): status and messages, images, models, NeMOs, decoding,
// outputs files and streams. Pose and detection are in api/geometry.cpp.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>
#include <mutex>
#include <new>

#include "api/internal.hpp"
#include "core/image.hpp"
#include "core/log.hpp"
#include "core/threads.hpp"
#include "nets/preprocess.hpp"
#include "weights/prepacked.hpp"
#include "weights/safetensors.hpp"

namespace nemo::api_impl {
namespace {

thread_local std::string last_error;

constexpr const char* kOutputsFormat = "nemo-outputs";

}  // namespace

nemo_status fail_status(const char* function) {
    nemo_status s = NEMO_ERROR_INTERNAL;
    std::string what;
    try {
        throw;
    } catch (const ArgumentError& e) {
        s = NEMO_ERROR_ARGUMENT;
        what = e.what();
    } catch (const nemo::Error& e) {
        s = NEMO_ERROR_FAILED;
        what = e.what();
    } catch (const std::bad_alloc&) {
        s = NEMO_ERROR_OUT_OF_MEMORY;
        what = "out of memory";
    } catch (const std::exception& e) {
        what = e.what();
    } catch (...) {
        what = "unknown exception";
    }
    try {
        // A caller's mistake names the function; the engine's messages name file and tensor.
        last_error = s == NEMO_ERROR_ARGUMENT ? std::string(function) + ": " + what : what;
    } catch (...) {
        last_error.clear();  // no memory even for the message: the status says it
    }
    return s;
}

void check_size(size_t struct_size, size_t known, const char* what) {
    if (struct_size < sizeof(size_t) || struct_size > known)
        bad_argument(what, ".struct_size is ", struct_size, ", this library knows ", known,
                     " bytes (fill it with its _init function)");
}

double finite(double v, const char* what) {
    if (!std::isfinite(v)) bad_argument(what, " is not finite (", v, ")");
    return v;
}

std::vector<Tensor> images(const nemo_image* imgs, size_t count, const char* what) {
    if (count == 0) bad_argument("no ", what, " given");
    need(imgs, what);
    constexpr int64_t kMaxSide = 1 << 16;
    std::vector<Tensor> out;
    out.reserve(count);
    for (size_t i = 0; i < count; ++i) {
        const nemo_image& im = imgs[i];
        if (im.height < 1 || im.width < 1 || im.height > kMaxSide || im.width > kMaxSide)
            bad_argument(what, "[", i, "] is ", im.width, " x ", im.height,
                         " pixels (1 to 65536 per side)");
        if (!im.data) bad_argument(what, "[", i, "].data is NULL");
        out.push_back(array(im.data, {im.height, im.width, 3}, what));
    }
    return out;
}

Tensor array(const float* data, std::initializer_list<int64_t> shape, const char* what) {
    need(data, what);
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    const std::span<const float> v(data, size_t(n));
    if (const int64_t bad = first_non_finite(v); bad >= 0)
        bad_argument(what, " has a non-finite value at element ", bad, " (", v[size_t(bad)], ")");
    return Tensor::from(std::vector<int64_t>(shape), v);
}

nemo_array view(const Tensor& t, const char* what) {
    if (!t.defined()) bad_argument(what, " is not there (an outputs file without it?)");
    nemo_array a{};
    a.data = t.data();
    a.rank = int(t.dim());
    for (int i = 0; i < a.rank && i < 4; ++i) a.shape[i] = t.size(i);
    return a;
}

std::vector<NemoObject> nemos(const nemo_object* const* list, size_t count) {
    if (count == 0) bad_argument("no NeMO given");
    need(list, "nemos");
    std::vector<NemoObject> out;
    for (size_t i = 0; i < count; ++i) out.push_back(object_of(list[i]).obj);
    return out;
}

ModelThreads::ModelThreads(int threads) : saved_(exchange_num_threads(threads)) {}
ModelThreads::~ModelThreads() { exchange_num_threads(saved_); }

nemo_outputs* outputs_for(const Model& m, DecodedMaps maps) {
    auto* o = new nemo_outputs;
    o->maps = std::move(maps);
    o->model_identity = m.identity();
    const auto& cm = m.config().dpt_conf_mode;
    o->conf_mode = cm.name;
    o->conf_min = cm.vmin;
    o->conf_max = cm.vmax;
    return o;
}

}  // namespace nemo::api_impl

using namespace nemo;
using namespace nemo::api_impl;

namespace {

// DecodedMaps members by nemo_map, and NemoObject members by nemo_object_tensor.
constexpr Tensor DecodedMaps::*kMaps[NEMO_MAP_COUNT] = {
    &DecodedMaps::pts3d, &DecodedMaps::conf, &DecodedMaps::depth_scaled,
    &DecodedMaps::depth_scaled_conf, &DecodedMaps::mask, &DecodedMaps::mask_full};
constexpr const char* kMapNames[NEMO_MAP_COUNT] = {"pts3d", "conf", "depth_scaled",
                                                   "depth_scaled_conf", "mask", "mask_full"};
constexpr Tensor NemoObject::*kTensors[NEMO_OBJECT_TENSOR_COUNT] = {
    &NemoObject::surface_points, &NemoObject::features_3d, &NemoObject::features_3d_updated,
    &NemoObject::sample_points, &NemoObject::distances, &NemoObject::gradients};
constexpr const char* kTensorNames[NEMO_OBJECT_TENSOR_COUNT] = {
    "surface_points", "features_3d", "features_3d_updated", "sample_points", "distances",
    "gradients"};
constexpr int64_t kTensorCols[NEMO_OBJECT_TENSOR_COUNT] = {3, -1, -1, 3, 1, 3};  // -1: d

// A copy the caller frees with nemo_free (possibly an empty one: malloc of 0 bytes).
float* malloc_copy(const Tensor& t) {
    const size_t n = size_t(t.numel());
    auto* p = static_cast<float*>(std::malloc(std::max<size_t>(n, 1) * sizeof(float)));
    if (!p) throw std::bad_alloc();
    std::memcpy(p, t.data(), n * sizeof(float));
    return p;
}

const char* check_path(const char* path) {
    need(path, "path");
    if (!*path) bad_argument("path is empty");
    return path;
}

// The caller's options of nemo_image_official, checked before any work.
nemo_official_options official_options(const nemo_official_options* options, int64_t side) {
    if (side < 1 || side > kMaxImageSide || side * side > kMaxImagePixels)
        bad_argument("side is ", side, " (1 to ", kMaxImageSide, ", at most ", kMaxImagePixels,
                     " pixels)");
    const nemo_official_options o = read_struct(options, nemo_official_options_init, "options");
    const auto crop = enum_value(o.crop);  // a caller's out-of-range value is not UB
    if (crop != NEMO_OFFICIAL_WHOLE && crop != NEMO_OFFICIAL_CENTRE && crop != NEMO_OFFICIAL_BOX)
        bad_argument("options.crop is ", crop, ", not a nemo_official_crop");
    if (o.crop == NEMO_OFFICIAL_BOX) {
        constexpr int64_t kMaxOffset = int64_t(1) << 31;  // x0 + side stays far from overflow
        if (o.box_side < 1 || o.box_side > kMaxImageSide || o.box_side * o.box_side > kMaxImagePixels)
            bad_argument("options.box_side is ", o.box_side, " (1 to ", kMaxImageSide, ", at most ",
                         kMaxImagePixels, " pixels)");
        if (std::abs(o.box_x0) > kMaxOffset || std::abs(o.box_y0) > kMaxOffset)
            bad_argument("options.box_x0, box_y0 are ", o.box_x0, ", ", o.box_y0,
                         " (at most 2^31 from the image)");
    }
    return o;
}

// The official input of a decoded image: the crop of `o`, then Pillow's resize.
float* official_input(const RgbImage& image, int64_t side, const nemo_official_options& o) {
    if (o.crop == NEMO_OFFICIAL_CENTRE) return malloc_copy(image_to_tensor(frame_input(image, side)));
    if (o.crop == NEMO_OFFICIAL_BOX)
        return malloc_copy(image_to_tensor(box_input(image, o.box_x0, o.box_y0, o.box_side, side)));
    return malloc_copy(image_to_tensor(file_input(image, side)));
}

// nemo_precision's values (DEFAULT aside) are the engine's, so each converts to the other.
static_assert(int(kernels::Precision::f32) == NEMO_PRECISION_F32 &&
              int(kernels::Precision::bf16) == NEMO_PRECISION_BF16 &&
              int(kernels::Precision::int8) == NEMO_PRECISION_INT8);

// The engine's load options from the caller's (checked); `config_json`: the file's config.
LoadOptions engine_load_options(const char* path, const nemo_load_options& o,
                                std::string* config_json) {
    const auto precision = enum_value(o.precision);  // a caller's out-of-range value is not UB
    if (precision < NEMO_PRECISION_DEFAULT || precision > NEMO_PRECISION_INT8)
        bad_argument("options.precision is ", precision, " (-1 default, 0 f32, 1 bf16 or 2 int8)");
    if (o.threads < 0) bad_argument("options.threads is ", o.threads, " (0 = all cores)");
    if (o.cache != 0 && o.cache != 1) bad_argument("options.cache is ", o.cache, " (0 or 1)");
    LoadOptions lo;
    lo.cache = o.cache == 1;
    if (o.cache_dir) lo.cache_dir = o.cache_dir;
    if (std::filesystem::exists(path)) {
        const auto file = weights::SafeTensorsFile::open(path);
        *config_json = file.metadata("config").value_or("");
        // A pre-packed file loads in the precision it was packed with.
        if (o.precision == NEMO_PRECISION_DEFAULT && weights::is_prepacked(file))
            lo.precision = weights::PrepackedSource(file).precision();
    }
    if (o.precision != NEMO_PRECISION_DEFAULT) lo.precision = kernels::Precision(o.precision);
    return lo;
}

}  // namespace

namespace {

struct LogTarget {
    nemo_log_callback callback;
    void* user;
};

void forward_log(int level, const char* text, void* target) {
    static_assert(int(LogLevel::info) == NEMO_LOG_INFO && int(LogLevel::warning) == NEMO_LOG_WARNING &&
                  int(LogLevel::error) == NEMO_LOG_ERROR);
    const auto* t = static_cast<const LogTarget*>(target);
    t->callback(static_cast<nemo_log_level>(level), text, t->user);
}

}  // namespace

extern "C" {

const char* nemo_version(void) {
#define NEMO_STR2(x) #x
#define NEMO_STR(x) NEMO_STR2(x)
    return NEMO_STR(NEMO_VERSION_MAJOR) "." NEMO_STR(NEMO_VERSION_MINOR) "." NEMO_STR(
        NEMO_VERSION_PATCH);
#undef NEMO_STR
#undef NEMO_STR2
}

const char* nemo_last_error(void) { return last_error.c_str(); }

const char* nemo_status_name(nemo_status s) {
    switch (s) {
        case NEMO_OK: return "ok";
        case NEMO_ERROR_ARGUMENT: return "argument";
        case NEMO_ERROR_FAILED: return "failed";
        case NEMO_ERROR_UNSUPPORTED: return "unsupported";
        case NEMO_ERROR_OUT_OF_MEMORY: return "out of memory";
        case NEMO_ERROR_INTERNAL: return "internal";
    }
    return "unknown status";
}

void nemo_free(void* p) { std::free(p); }

void nemo_log_set(nemo_log_callback callback, void* user) {
    // core/log's sink takes the level as an int and one user pointer: it calls forward_log
    // with the caller's pair, kept for the life of the process since a message already on
    // its way on another thread may still read a pair replaced here.
    static std::mutex mutex;
    static std::vector<std::unique_ptr<LogTarget>> targets;
    if (!callback) return set_log_sink(nullptr, nullptr);
    const std::lock_guard lock(mutex);
    targets.push_back(std::make_unique<LogTarget>(LogTarget{callback, user}));
    set_log_sink(forward_log, targets.back().get());
}

nemo_status nemo_image_load(const char* path, float** rgb, int64_t* height, int64_t* width) {
    return guard("nemo_image_load", [&] {
        check_path(path);
        need(rgb, "rgb");
        need(height, "height");
        need(width, "width");
        const Tensor t = image_to_tensor(load_image(path));
        *rgb = malloc_copy(t);
        *height = t.size(0);
        *width = t.size(1);
    });
}

void nemo_official_options_init(nemo_official_options* o) { init_struct(o); }

nemo_status nemo_image_official(const uint8_t* pixels, int64_t height, int64_t width, int64_t side,
                                const nemo_official_options* options, float** rgb) {
    return guard("nemo_image_official", [&] {
        need(pixels, "pixels");
        need(rgb, "rgb");
        const nemo_official_options o = official_options(options, side);
        if (height < 1 || width < 1 || height > kMaxImageSide || width > kMaxImageSide ||
            height * width > kMaxImagePixels)
            bad_argument("the image is ", width, " x ", height, " pixels (1 to ", kMaxImageSide,
                         " per side, at most ", kMaxImagePixels, ")");
        const size_t bytes = size_t(height * width * 3);
        const RgbImage image{int(width), int(height), std::vector<uint8_t>(pixels, pixels + bytes)};
        *rgb = official_input(image, side, o);
    });
}

nemo_status nemo_image_load_official(const char* path, int64_t side,
                                     const nemo_official_options* options, float** rgb) {
    return guard("nemo_image_load_official", [&] {
        check_path(path);
        need(rgb, "rgb");
        const nemo_official_options o = official_options(options, side);
        *rgb = official_input(load_image(path), side, o);
    });
}

nemo_status nemo_depth_load(const char* path, double scale, float** depth, int64_t* height,
                            int64_t* width) {
    return guard("nemo_depth_load", [&] {
        check_path(path);
        if (!(finite(scale, "scale") > 0)) bad_argument("scale must be positive, is ", scale);
        need(depth, "depth");
        need(height, "height");
        need(width, "width");
        const Tensor t = load_depth_png(path, scale);
        *depth = malloc_copy(t);
        *height = t.size(0);
        *width = t.size(1);
    });
}

nemo_status nemo_sample_points_load(const char* path, float** points, int64_t* n) {
    return guard("nemo_sample_points_load", [&] {
        check_path(path);
        need(points, "points");
        need(n, "n");
        const Tensor t = weights::SafeTensorsFile::open(path).load("sample_points", {-1, 3});
        *points = malloc_copy(t);
        *n = t.size(0);
    });
}

nemo_status nemo_file_fingerprint(const char* path, char* buf, size_t size) {
    return guard("nemo_file_fingerprint", [&] {
        check_path(path);
        need(buf, "buf");
        const std::string f = weights::SafeTensorsFile::open(path).fingerprint();
        if (size < f.size() + 1)
            bad_argument("size is ", size, ", the fingerprint needs ", f.size() + 1, " bytes");
        std::memcpy(buf, f.c_str(), f.size() + 1);
    });
}

// ---- model -------------------------------------------------------------------------------

void nemo_load_options_init(nemo_load_options* o) {
    init_struct(o);
    if (o) {
        o->precision = NEMO_PRECISION_DEFAULT;
        o->cache = 1;
    }
}

nemo_status nemo_model_load(const char* path, const nemo_load_options* options,
                            nemo_model** model) {
    return guard("nemo_model_load", [&] {
        check_path(path);
        need(model, "model");
        const nemo_load_options o = read_struct(options, nemo_load_options_init, "options");
        auto m = std::make_unique<nemo_model>();
        m->threads->store(o.threads);
        const LoadOptions lo = engine_load_options(path, o, &m->config_json);
        const ModelThreads threads(*m);
        m->model = Model::load(path, lo);
        *model = m.release();
    });
}

nemo_status nemo_model_pack(const char* path, const nemo_load_options* options,
                            const char* out_path) {
    return guard("nemo_model_pack", [&] {
        check_path(path);
        check_path(out_path);
        const nemo_load_options o = read_struct(options, nemo_load_options_init, "options");
        std::string config;
        const LoadOptions lo = engine_load_options(path, o, &config);
        const ModelThreads threads(o.threads);
        Model::pack(path, out_path, lo);
    });
}

void nemo_model_free(nemo_model* m) { free_handle(m, kModelTag); }

nemo_status nemo_model_set_threads(nemo_model* m, int threads) {
    return guard("nemo_model_set_threads", [&] {
        model_of(m);
        if (threads < 0) bad_argument("threads is ", threads, " (0 = all cores)");
        m->threads->store(threads);
    });
}

void nemo_model_info_init(nemo_model_info* i) { init_struct(i); }

nemo_status nemo_model_get_info(const nemo_model* m, nemo_model_info* info) {
    return guard("nemo_model_get_info", [&] {
        const Model& model = model_of(m).model;
        nemo_model_info i;
        nemo_model_info_init(&i);
        i.image_size = model.image_size();
        i.token_grid = model.token_grid();
        i.width = model.width();
        i.precision = nemo_precision(model.precision());
        i.threads = m->threads->load();
        i.path = model.path().c_str();
        i.identity = model.identity().c_str();
        i.config_json = m->config_json.c_str();
        i.conf_mode = model.config().dpt_conf_mode.name.c_str();
        i.conf_min = model.config().dpt_conf_mode.vmin;
        i.conf_max = model.config().dpt_conf_mode.vmax;
        i.patch = model.backbone().patch_size();
        i.vit_width = model.backbone().width();
        write_struct(i, info, "info");
    });
}

// ---- NeMO objects ---------------------------------------------------------------------------

const char* nemo_object_tensor_name(nemo_object_tensor which) {
    return which >= 0 && which < NEMO_OBJECT_TENSOR_COUNT ? kTensorNames[which] : nullptr;
}

void nemo_encode_options_init(nemo_encode_options* o) { init_struct(o); }

nemo_status nemo_model_encode(const nemo_model* m, const nemo_image* templates, size_t count,
                              const nemo_encode_options* options, nemo_object** nemo) {
    return guard("nemo_model_encode", [&] {
        const nemo_model& model = model_of(m);
        need(options, "options");
        need(nemo, "nemo");
        const nemo_encode_options o = read_struct(options, nemo_encode_options_init, "options");
        if ((o.num_points > 0) == (o.sample_points != nullptr))
            bad_argument("give options.num_points > 0 or options.sample_points, not both");
        constexpr int64_t kMaxPoints = int64_t(1) << 24;
        const int64_t n = o.sample_points ? o.num_sample_points : o.num_points;
        if (n < 1 || n > kMaxPoints)
            bad_argument("the number of points is ", n, " (1 to ", kMaxPoints, ")");
        const std::vector<Tensor> t = images(templates, count, "templates");
        const Tensor points = o.sample_points ? array(o.sample_points, {n, 3}, "sample_points")
                                              : Tensor();
        const ModelThreads threads(model);
        auto out = std::make_unique<nemo_object>();
        out->obj = points.defined() ? model.model.encode(t, points)
                                    : model.model.encode(t, n, o.seed);
        *nemo = out.release();
    });
}

void nemo_object_arrays_init(nemo_object_arrays* a) { init_struct(a); }

nemo_status nemo_object_create(const nemo_object_arrays* arrays, nemo_object** nemo) {
    return guard("nemo_object_create", [&] {
        need(arrays, "arrays");
        need(nemo, "nemo");
        const nemo_object_arrays a = read_struct(arrays, nemo_object_arrays_init, "arrays");
        constexpr int64_t kMax = int64_t(1) << 24;
        if (a.num_points < 1 || a.num_points > kMax || a.width < 1 || a.width > kMax)
            bad_argument("arrays: num_points ", a.num_points, " and width ", a.width,
                         " must be in 1 to ", kMax);
        if (a.num_templates < 0 || a.image_size < 0)
            bad_argument("arrays: num_templates and image_size must be >= 0");
        auto out = std::make_unique<nemo_object>();
        NemoObject& o = out->obj;
        for (int k = 0; k < NEMO_OBJECT_TENSOR_COUNT; ++k) {
            const int64_t cols = kTensorCols[k] < 0 ? a.width : kTensorCols[k];
            o.*kTensors[k] = array(a.data[k], {a.num_points, cols}, kTensorNames[k]);
        }
        o.model_fingerprint = a.model_identity ? a.model_identity : "";
        o.num_templates = a.num_templates;
        o.image_size = a.image_size;
        try {
            o.validate("(from arrays)");
        } catch (const nemo::Error& e) {
            throw ArgumentError(e.what());
        }
        *nemo = out.release();
    });
}

nemo_status nemo_object_load(const char* path, nemo_object** nemo) {
    return guard("nemo_object_load", [&] {
        check_path(path);
        need(nemo, "nemo");
        auto out = std::make_unique<nemo_object>();
        out->obj = NemoObject::load(path);
        *nemo = out.release();
    });
}

nemo_status nemo_object_save(const nemo_object* o, const char* path) {
    return guard("nemo_object_save", [&] { object_of(o).obj.save(check_path(path)); });
}

void nemo_object_free(nemo_object* o) { free_handle(o, kObjectTag); }

nemo_status nemo_object_get(const nemo_object* o, nemo_object_tensor which, nemo_array* out) {
    return guard("nemo_object_get", [&] {
        const NemoObject& obj = object_of(o).obj;
        need(out, "out");
        if (which < 0 || which >= NEMO_OBJECT_TENSOR_COUNT)
            bad_argument("which is ", int(which), " (0 to ", NEMO_OBJECT_TENSOR_COUNT - 1, ")");
        *out = view(obj.*kTensors[which], kTensorNames[which]);
    });
}

void nemo_object_info_init(nemo_object_info* i) { init_struct(i); }

nemo_status nemo_object_get_info(const nemo_object* o, nemo_object_info* info) {
    return guard("nemo_object_get_info", [&] {
        const NemoObject& obj = object_of(o).obj;
        nemo_object_info i;
        nemo_object_info_init(&i);
        i.num_points = obj.num_points();
        i.width = obj.dim();
        i.num_templates = obj.num_templates;
        i.image_size = obj.image_size;
        i.model_identity = obj.model_fingerprint.c_str();
        if (const auto& s = obj.mesh_to_nemo) {
            i.has_mesh_to_nemo = 1;
            std::copy(s->rotation.begin(), s->rotation.end(), i.mesh_to_nemo.rotation);
            std::copy(s->translation.begin(), s->translation.end(), i.mesh_to_nemo.translation);
            i.mesh_to_nemo.scale = s->scale;
        }
        write_struct(i, info, "info");
    });
}

namespace {

Similarity similarity(const nemo_similarity& s, const char* what) {
    Similarity out;
    std::array<double, 9> R;
    for (int i = 0; i < 9; ++i) R[size_t(i)] = finite(s.rotation[i], what);
    for (int i = 0; i < 3; ++i) out.translation[size_t(i)] = float(finite(s.translation[i], what));
    out.scale = float(finite(s.scale, what));
    if (!(out.scale > 0)) bad_argument(what, ".scale must be positive, is ", out.scale);
    try {
        nets::check_rotation(R, std::string(what) + ".rotation");
    } catch (const nemo::Error& e) {
        throw ArgumentError(e.what());
    }
    std::copy(s.rotation, s.rotation + 9, out.rotation.begin());
    return out;
}

}  // namespace

nemo_status nemo_object_set_mesh_to_nemo(nemo_object* o, const nemo_similarity* s) {
    return guard("nemo_object_set_mesh_to_nemo", [&] {
        object_of(o);
        if (s)
            o->obj.mesh_to_nemo = similarity(*s, "mesh_to_nemo");
        else
            o->obj.mesh_to_nemo.reset();
    });
}

nemo_status nemo_model_point_encoder(const nemo_model* m, const float* points, int64_t n,
                                     float* out) {
    return guard("nemo_model_point_encoder", [&] {
        const nemo_model& model = model_of(m);
        need(out, "out");
        if (n < 1 || n > (int64_t(1) << 24)) bad_argument("n is ", n, " (1 to 2^24)");
        const Tensor q = array(points, {n, 3}, "points");
        const ModelThreads threads(model);
        const Tensor f = model.model.encoder().encode_points(q);
        std::copy(f.values().begin(), f.values().end(), out);
    });
}

nemo_status nemo_model_vit_tokens(const nemo_model* m, const float* images, int64_t count,
                                  int64_t side, float* out) {
    return guard("nemo_model_vit_tokens", [&] {
        const nemo_model& model = model_of(m);
        need(out, "out");
        const int64_t P = model.model.backbone().patch_size();
        if (count < 1 || count > 4096) bad_argument("count is ", count, " (1 to 4096)");
        if (side < P || side > kMaxImageSide || side % P != 0)
            bad_argument("side is ", side, ": a multiple of the patch ", P, " up to ", kMaxImageSide);
        const Tensor x = array(images, {count, side, side, 3}, "images");
        const ModelThreads threads(model);
        const Tensor t = model.model.backbone().vit_tokens(x);
        std::copy(t.values().begin(), t.values().end(), out);
    });
}

nemo_status nemo_model_update_nemo(const nemo_model* m, const nemo_object* nemo, int force,
                                   nemo_object** out) {
    return guard("nemo_model_update_nemo", [&] {
        const nemo_model& model = model_of(m);
        const NemoObject& obj = object_of(nemo).obj;
        need(out, "out");
        const ModelThreads threads(model);
        auto o = std::make_unique<nemo_object>();
        o->obj = model.model.update(obj, force != 0);
        *out = o.release();
    });
}

nemo_status nemo_model_transform(const nemo_model* m, const nemo_object* nemo,
                                 const nemo_similarity* T, int force, nemo_object** out) {
    return guard("nemo_model_transform", [&] {
        const nemo_model& model = model_of(m);
        const NemoObject& obj = object_of(nemo).obj;
        need(T, "T");
        need(out, "out");
        const Similarity s = similarity(*T, "T");
        const ModelThreads threads(model);
        auto o = std::make_unique<nemo_object>();
        o->obj = model.model.transform(obj, s, force != 0);
        *out = o.release();
    });
}

nemo_status nemo_model_concat(const nemo_model* m, const nemo_object* const* list, size_t count,
                              int force, nemo_object** out) {
    return guard("nemo_model_concat", [&] {
        const nemo_model& model = model_of(m);
        const std::vector<NemoObject> objs = nemos(list, count);
        need(out, "out");
        auto o = std::make_unique<nemo_object>();
        o->obj = model.model.concat(objs, force != 0);
        *out = o.release();
    });
}

// ---- decoding -------------------------------------------------------------------------------

const char* nemo_map_name(nemo_map which) {
    return which >= 0 && which < NEMO_MAP_COUNT ? kMapNames[which] : nullptr;
}

void nemo_decode_timings_init(nemo_decode_timings* t) { init_struct(t); }
void nemo_decode_options_init(nemo_decode_options* o) { init_struct(o); }

nemo_status nemo_decode(const nemo_model* m, const nemo_object* const* list, size_t num_nemos,
                        const nemo_image* queries, size_t num_queries,
                        const nemo_decode_options* options, nemo_outputs** outputs) {
    return guard("nemo_decode", [&] {
        const nemo_decode_options o = read_struct(options, nemo_decode_options_init, "options");
        if (o.force != 0 && o.force != 1) bad_argument("options.force is ", o.force, " (0 or 1)");
        if (o.timings) check_size(o.timings->struct_size, sizeof *o.timings, "options.timings");
        const nemo_stream* st = o.stream ? &handle(o.stream, kStreamTag, "options.stream") : nullptr;
        if (st) {
            if (list || num_nemos) bad_argument("options.stream is given: nemos must be NULL, num_nemos 0");
            if (o.force) bad_argument("options.force with a stream: force is nemo_stream_create's");
            // A stream holds a copy of its model's handle: the same model shares one identity.
            if (m && &model_of(m).model.identity() != &st->stream.model().identity())
                bad_argument("options.stream was made with another model");
        } else {
            model_of(m);
        }
        const std::vector<NemoObject> objs = st ? std::vector<NemoObject>() : nemos(list, num_nemos);
        const std::vector<Tensor> q = images(queries, num_queries, "queries");
        need(outputs, "outputs");
        const int64_t count = st ? st->stream.size() : int64_t(objs.size());
        if (o.nemo_of)
            for (size_t i = 0; i < num_queries; ++i)
                if (o.nemo_of[i] < 0 || o.nemo_of[i] >= count)
                    bad_argument("options.nemo_of[", i, "] is ", o.nemo_of[i], ", there are ",
                                 count, " NeMOs");
        Model::DecodeTimes times;
        const Model::DecodeOptions engine{
            o.force == 1, o.nemo_of ? std::span(o.nemo_of, num_queries) : std::span<const int64_t>(),
            o.timings ? &times : nullptr};
        const ModelThreads threads = st ? ModelThreads(*st) : ModelThreads(*m);
        const Model& model = st ? st->stream.model() : m->model;
        *outputs = outputs_for(model, st ? st->stream.decode(q, engine) : model.decode(objs, q, engine));
        if (!o.timings) return;
        nemo_decode_timings ms;
        init_struct(&ms);
        ms.preprocess_ms = times.preprocess * 1e3;
        ms.backbone_ms = times.backbone * 1e3;
        ms.tokens_ms = times.tokens * 1e3;
        ms.head_ms = times.head * 1e3;
        ms.threads = num_threads();
        write_struct(ms, o.timings, "options.timings");
    });
}

nemo_status nemo_outputs_get(const nemo_outputs* o, nemo_map which, nemo_array* out) {
    return guard("nemo_outputs_get", [&] {
        const DecodedMaps& maps = outputs_of(o).maps;
        need(out, "out");
        if (which < 0 || which >= NEMO_MAP_COUNT)
            bad_argument("which is ", int(which), " (0 to ", NEMO_MAP_COUNT - 1, ")");
        *out = view(maps.*kMaps[which], kMapNames[which]);
    });
}

nemo_status nemo_outputs_size(const nemo_outputs* o, int64_t* rows, int64_t* side) {
    return guard("nemo_outputs_size", [&] {
        const DecodedMaps& maps = outputs_of(o).maps;
        need(rows, "rows");
        need(side, "side");
        *rows = maps.pts3d.defined() ? maps.pts3d.size(0) : 0;  // no instances detected
        *side = maps.pts3d.defined() ? maps.pts3d.size(1) : 0;
    });
}

nemo_status nemo_outputs_save(const nemo_outputs* o, const char* path) {
    return guard("nemo_outputs_save", [&] {
        const nemo_outputs& out = outputs_of(o);
        check_path(path);
        weights::SafeTensorsWriter w;
        for (int k = 0; k < NEMO_MAP_COUNT; ++k)
            if ((out.maps.*kMaps[k]).defined()) w.add(kMapNames[k], out.maps.*kMaps[k]);
        w.set_metadata("format", kOutputsFormat);
        w.set_metadata("model_fingerprint", out.model_identity);
        w.set_metadata("conf_mode", out.conf_mode);
        w.set_metadata("conf_min", std::to_string(out.conf_min));
        w.set_metadata("conf_max", std::to_string(out.conf_max));
        w.write(path);
    });
}

nemo_status nemo_outputs_load(const char* path, nemo_outputs** outputs) {
    return guard("nemo_outputs_load", [&] {
        check_path(path);
        need(outputs, "outputs");
        const auto f = weights::SafeTensorsFile::open(path);
        const std::string format = f.metadata("format").value_or("none");
        NEMO_CHECK(format == kOutputsFormat, path, ": not a decoder-output file (format is '",
                   printable(format), "')");
        auto o = std::make_unique<nemo_outputs>();
        DecodedMaps& maps = o->maps;
        maps.pts3d = f.load("pts3d", {-1, -1, -1, 3});
        const int64_t rows = maps.pts3d.size(0), S = maps.pts3d.size(1);
        NEMO_CHECK(maps.pts3d.size(2) == S, path, ": pts3d is ", maps.pts3d.shape_str(),
                   ", not [rows, S, S, 3]");
        for (int k = 1; k < NEMO_MAP_COUNT; ++k)
            if (k == NEMO_MAP_CONF || f.contains(kMapNames[k]))
                maps.*kMaps[k] = f.load(kMapNames[k], {rows, S, S});
        o->model_identity = f.metadata("model_fingerprint").value_or("");
        o->conf_mode = f.metadata("conf_mode").value_or("");
        const auto num = [&](const char* key) {
            const auto v = f.metadata(key);
            if (!v) return 0.0;
            char* end = nullptr;
            const double d = std::strtod(v->c_str(), &end);
            NEMO_CHECK(end != v->c_str() && *end == 0 && std::isfinite(d), path, ": metadata ",
                       key, " is not a number ('", printable(*v), "')");
            return d;
        };
        o->conf_min = num("conf_min");
        o->conf_max = num("conf_max");
        *outputs = o.release();
    });
}

void nemo_outputs_free(nemo_outputs* o) { free_handle(o, kOutputsTag); }

// ---- streams --------------------------------------------------------------------------------

nemo_status nemo_stream_create(const nemo_model* m, const nemo_object* const* list, size_t count,
                               int force, nemo_stream** stream) {
    return guard("nemo_stream_create", [&] {
        const nemo_model& model = model_of(m);
        std::vector<NemoObject> objs = nemos(list, count);
        need(stream, "stream");
        const ModelThreads threads(model);
        *stream = new nemo_stream{kStreamTag, model.threads, Stream(model.model, std::move(objs), force != 0)};
    });
}

void nemo_stream_free(nemo_stream* s) { free_handle(s, kStreamTag); }

}  // extern "C"
