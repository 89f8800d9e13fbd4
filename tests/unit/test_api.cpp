// The public C API (api/nemo/nemo.h) on the bundled model: mistakes return a status and a
// message (null and wrong-kind handles, null pointers, bad sizes, non-finite numbers), never
// a crash; results equal the engine's own; a model's thread count holds for its calls on
// the calling thread only; messages are per thread.
#include <catch2/catch.hpp>

#include <nemo/nemo.h>
#include <nemo/nemo.hpp>
#include <omp.h>

#include <cmath>
#include <cstddef>
#include <cstring>
#include <filesystem>
#include <string>
#include <random>
#include <thread>
#include <unistd.h>
#include <vector>

#include <filesystem>
#include <unistd.h>

#include "core/image.hpp"
#include "geometry/align.hpp"
#include "geometry/detect.hpp"
#include "geometry/icp.hpp"
#include "geometry/mesh.hpp"
#include "geometry/reconstruct.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "test_util.hpp"
#include "weights/config.hpp"
#include "weights/safetensors.hpp"

namespace {

const std::string kWeights = std::string(NEMO_TESTS_DIR) + "/../weights/default/model.safetensors";
const std::string kDemo = std::string(NEMO_TESTS_DIR) + "/../weights/default/demo/";

bool has(const char* text) { return std::strstr(nemo_last_error(), text) != nullptr; }

// A grey image [h, w, 3] with a brighter square, owned here.
struct Picture {
    std::vector<float> rgb;
    nemo_image image{};
    Picture(int64_t h, int64_t w) : rgb(size_t(h * w * 3), 0.4f) {
        for (int64_t y = h / 4; y < 3 * h / 4; ++y)
            for (int64_t x = w / 4; x < 3 * w / 4; ++x)
                for (int c = 0; c < 3; ++c) rgb[size_t((y * w + x) * 3 + c)] = 0.2f + 0.3f * c;
        image = {rgb.data(), h, w};
    }
};

nemo_model* load(int threads = 0) {
    nemo_load_options o;
    nemo_load_options_init(&o);
    o.threads = threads;
    nemo_model* m = nullptr;
    REQUIRE(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_OK);
    return m;
}

nemo_object* encode(const nemo_model* m, const Picture& p, int64_t n) {
    nemo_encode_options eo;
    nemo_encode_options_init(&eo);
    eo.num_points = n;
    nemo_object* obj = nullptr;
    REQUIRE(nemo_model_encode(m, &p.image, 1, &eo, &obj) == NEMO_OK);
    return obj;
}

}  // namespace

TEST_CASE("api: version and status names", "[api]") {
    const std::string v = std::to_string(NEMO_VERSION_MAJOR) + "." +
                          std::to_string(NEMO_VERSION_MINOR) + "." +
                          std::to_string(NEMO_VERSION_PATCH);
    CHECK(v == nemo_version());
    CHECK(std::string(nemo_status_name(NEMO_ERROR_ARGUMENT)) == "argument");
    CHECK(std::string(nemo_map_name(NEMO_MAP_MASK_FULL)) == "mask_full");
    CHECK(nemo_map_name(nemo_map(NEMO_MAP_COUNT)) == nullptr);
    CHECK(std::string(nemo_object_tensor_name(NEMO_FEATURES_3D_UPDATED)) == "features_3d_updated");
}

TEST_CASE("api: a caller built against an older, shorter struct", "[api]") {
    nemo_model* m = load(2);
    nemo_model_info info;
    std::memset(&info, 0x55, sizeof info);
    info.struct_size = offsetof(nemo_model_info, threads);  // knows the fields before threads
    REQUIRE(nemo_model_get_info(m, &info) == NEMO_OK);
    CHECK(info.struct_size == offsetof(nemo_model_info, threads));
    CHECK(info.image_size == 64);
    int untouched;
    std::memset(&untouched, 0x55, sizeof untouched);
    CHECK(info.threads == untouched);
    nemo_load_options lo;
    nemo_load_options_init(&lo);
    lo.struct_size = offsetof(nemo_load_options, threads);  // no threads field: the default
    lo.threads = 7;
    nemo_model* m2 = nullptr;
    REQUIRE(nemo_model_load(kWeights.c_str(), &lo, &m2) == NEMO_OK);
    nemo_model_info_init(&info);
    REQUIRE(nemo_model_get_info(m2, &info) == NEMO_OK);
    CHECK(info.threads == 0);
    nemo_model_free(m2);
    nemo_model_free(m);
}

TEST_CASE("api: null handles, wrong kinds and null pointers are errors", "[api]") {
    nemo_model_info info;
    nemo_model_info_init(&info);
    CHECK(nemo_model_get_info(nullptr, &info) == NEMO_ERROR_ARGUMENT);
    CHECK(has("nemo_model_get_info: model is NULL"));
    nemo_model* m = load();
    Picture p(40, 56);
    nemo_object* obj = encode(m, p, 16);
    // An object where a model belongs (and back) is refused by its tag.
    CHECK(nemo_model_get_info(reinterpret_cast<const nemo_model*>(obj), &info) == NEMO_ERROR_ARGUMENT);
    CHECK(has("not a model handle"));
    nemo_object_info oi;
    nemo_object_info_init(&oi);
    CHECK(nemo_object_get_info(reinterpret_cast<const nemo_object*>(m), &oi) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_model_get_info(m, nullptr) == NEMO_ERROR_ARGUMENT);

    nemo_encode_options eo;
    nemo_encode_options_init(&eo);
    eo.num_points = 8;
    nemo_object* out = reinterpret_cast<nemo_object*>(&eo);  // untouched on failure
    CHECK(nemo_model_encode(m, nullptr, 1, &eo, &out) == NEMO_ERROR_ARGUMENT);
    CHECK(has("templates is NULL"));
    CHECK(nemo_model_encode(m, &p.image, 1, nullptr, &out) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_model_encode(m, &p.image, 1, &eo, nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(out == reinterpret_cast<nemo_object*>(&eo));
    nemo_outputs* maps = nullptr;
    CHECK(nemo_decode(m, nullptr, 1, &p.image, 1, nullptr, &maps) == NEMO_ERROR_ARGUMENT);
    const nemo_object* none[1] = {nullptr};
    CHECK(nemo_decode(m, none, 1, &p.image, 1, nullptr, &maps) == NEMO_ERROR_ARGUMENT);
    CHECK(has("nemo is NULL"));
    CHECK(nemo_object_save(obj, nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_outputs_get(nullptr, NEMO_MAP_PTS3D, nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_decode(nullptr, &obj, 1, &p.image, 1, nullptr, &maps) == NEMO_ERROR_ARGUMENT);
    CHECK(has("model is NULL"));
    CHECK(maps == nullptr);
    // Every free takes NULL.
    nemo_model_free(nullptr);
    nemo_object_free(nullptr);
    nemo_outputs_free(nullptr);
    nemo_stream_free(nullptr);
    nemo_detection_free(nullptr);
    nemo_free(nullptr);
    nemo_object_free(obj);
    nemo_model_free(m);
}

TEST_CASE("api: bad sizes, shapes and non-finite numbers are errors", "[api]") {
    nemo_model* m = load();
    Picture p(40, 56);
    nemo_encode_options eo;
    nemo_encode_options_init(&eo);
    nemo_object* obj = nullptr;
    CHECK(nemo_model_encode(m, &p.image, 1, &eo, &obj) == NEMO_ERROR_ARGUMENT);  // no points
    const float pts[6] = {0, 0, 0, 0.5f, 0.5f, 0.5f};
    eo.num_points = 2;
    eo.sample_points = pts;
    eo.num_sample_points = 2;
    CHECK(nemo_model_encode(m, &p.image, 1, &eo, &obj) == NEMO_ERROR_ARGUMENT);  // both
    eo.num_points = 0;
    CHECK(nemo_model_encode(m, &p.image, 0, &eo, &obj) == NEMO_ERROR_ARGUMENT);  // no templates
    nemo_image empty = {p.rgb.data(), 0, 56};
    CHECK(nemo_model_encode(m, &empty, 1, &eo, &obj) == NEMO_ERROR_ARGUMENT);
    CHECK(has("pixels"));
    eo.struct_size = sizeof eo + 8;  // a newer caller's struct
    CHECK(nemo_model_encode(m, &p.image, 1, &eo, &obj) == NEMO_ERROR_ARGUMENT);
    CHECK(has("struct_size"));
    eo.struct_size = sizeof eo;
    Picture bad(40, 56);
    bad.rgb[77] = std::nanf("");
    CHECK(nemo_model_encode(m, &bad.image, 1, &eo, &obj) == NEMO_ERROR_ARGUMENT);
    CHECK(has("non-finite value at element 77"));
    CHECK(obj == nullptr);
    REQUIRE(nemo_model_encode(m, &p.image, 1, &eo, &obj) == NEMO_OK);

    nemo_outputs* out = nullptr;
    REQUIRE(nemo_decode(m, &obj, 1, &p.image, 1, nullptr, &out) == NEMO_OK);
    nemo_array a{};
    CHECK(nemo_outputs_get(out, nemo_map(7), &a) == NEMO_ERROR_ARGUMENT);
    nemo_pose_params pp;
    REQUIRE(nemo_model_pose_params(m, &pp) == NEMO_OK);
    nemo_box box = {0, 0, 40, 40};
    nemo_intrinsics K = {100, 100, 28, 20};
    nemo_pose pose;
    nemo_pose_init(&pose);
#if NEMO_WITH_OPENCV
    CHECK(nemo_outputs_pose(out, 1, &box, &K, &pp, &pose) == NEMO_ERROR_ARGUMENT);  // row
    CHECK(has("row 1 out of range"));
    box.x1 = std::nan("");
    CHECK(nemo_outputs_pose(out, 0, &box, &K, &pp, &pose) == NEMO_ERROR_ARGUMENT);
    CHECK(has("box.x1 is not finite"));
    box.x1 = 40;
    K.fx = 0;
    CHECK(nemo_outputs_pose(out, 0, &box, &K, &pp, &pose) == NEMO_ERROR_ARGUMENT);
    K.fx = 100;
    pp.min_points = 2;
    CHECK(nemo_outputs_pose(out, 0, &box, &K, &pp, &pose) == NEMO_ERROR_ARGUMENT);
    pp.min_points = 256;
    CHECK(nemo_pose_estimate(nullptr, nullptr, 0, &box, &K, &pp, &pose) == NEMO_ERROR_ARGUMENT);
    // A pose not found is a result, not an error.
    REQUIRE(nemo_outputs_pose(out, 0, &box, &K, &pp, &pose) == NEMO_OK);
    CHECK((pose.ok == 1) == (pose.reason[0] == 0));
    box.x1 = 50;  // not square: the engine's refusal
    CHECK(nemo_outputs_pose(out, 0, &box, &K, &pp, &pose) == NEMO_ERROR_FAILED);
#else
    CHECK(nemo_outputs_pose(out, 0, &box, &K, &pp, &pose) == NEMO_ERROR_UNSUPPORTED);
#endif

    // A NeMO from arrays: shapes come from num_points and width; NaN and NULL refused.
    nemo_object_info oi;
    nemo_object_info_init(&oi);
    REQUIRE(nemo_object_get_info(obj, &oi) == NEMO_OK);
    nemo_object_arrays arr;
    nemo_object_arrays_init(&arr);
    arr.num_points = oi.num_points;
    arr.width = oi.width;
    arr.model_identity = oi.model_identity;
    arr.num_templates = oi.num_templates;
    arr.image_size = oi.image_size;
    for (int k = 0; k < NEMO_OBJECT_TENSOR_COUNT; ++k) {
        REQUIRE(nemo_object_get(obj, nemo_object_tensor(k), &a) == NEMO_OK);
        arr.data[k] = a.data;
    }
    nemo_object* copy = nullptr;
    const nemo_status created = nemo_object_create(&arr, &copy);
    INFO(nemo_last_error());
    REQUIRE(created == NEMO_OK);
    nemo_object_free(copy);
    copy = nullptr;
    std::vector<float> dist(size_t(oi.num_points), std::nanf(""));
    const float* kept = arr.data[NEMO_DISTANCES];
    arr.data[NEMO_DISTANCES] = dist.data();
    CHECK(nemo_object_create(&arr, &copy) == NEMO_ERROR_ARGUMENT);
    CHECK(has("distances"));
    arr.data[NEMO_DISTANCES] = nullptr;
    CHECK(nemo_object_create(&arr, &copy) == NEMO_ERROR_ARGUMENT);
    arr.data[NEMO_DISTANCES] = kept;
    arr.num_points = 0;
    CHECK(nemo_object_create(&arr, &copy) == NEMO_ERROR_ARGUMENT);
    CHECK(copy == nullptr);

    const nemo_similarity notrot = {{1, 0, 0, 0, 2, 0, 0, 0, 1}, {0, 0, 0}, 1};
    CHECK(nemo_model_transform(m, obj, &notrot, 0, &copy) == NEMO_ERROR_ARGUMENT);
    CHECK(has("not a rotation"));

    // The square a 56 x 40 image is cut to: shorter side 40 -> 64 (x1.6), the longer
    // 56 -> 89, centre offset round(25 / 2) = 12 -> 7.5 image pixels.
    nemo_box crop{};
    REQUIRE(nemo_model_crop_box(m, 40, 56, &crop) == NEMO_OK);
    CHECK(crop.x0 == 7.5);
    CHECK(crop.y0 == 0);
    CHECK(crop.x1 == 47.5);
    CHECK(crop.y1 == 40);
    CHECK(nemo_model_crop_box(m, 0, 56, &crop) == NEMO_ERROR_ARGUMENT);

    // Files: failures name the file, nothing is left of a failed load.
    nemo_model* m2 = nullptr;
    CHECK(nemo_model_load("/nonexistent/model.safetensors", nullptr, &m2) == NEMO_ERROR_FAILED);
    CHECK(has("/nonexistent/model.safetensors"));
    CHECK(m2 == nullptr);
    nemo_outputs* o2 = nullptr;
    CHECK(nemo_outputs_load(kWeights.c_str(), &o2) == NEMO_ERROR_FAILED);
    CHECK(has("not a decoder-output file"));
    nemo_outputs_free(out);
    nemo_object_free(obj);
    nemo_model_free(m);
}

TEST_CASE("api: results are the engine's, bit for bit", "[api]") {
    nemo_model* m = load();
    const nemo::Model engine = nemo::Model::load(kWeights);
    const nemo::Tensor img = nemo::image_to_tensor(nemo::load_image(kDemo + "templates/template_0.png"));
    const nemo_image im = {img.data(), img.size(0), img.size(1)};
    nemo_encode_options eo;
    nemo_encode_options_init(&eo);
    eo.num_points = 64;
    eo.seed = 3;
    nemo_object* obj = nullptr;
    REQUIRE(nemo_model_encode(m, &im, 1, &eo, &obj) == NEMO_OK);
    const nemo::NemoObject ref = engine.encode(std::span(&img, 1), 64, 3);
    nemo_array a{};
    REQUIRE(nemo_object_get(obj, NEMO_SURFACE_POINTS, &a) == NEMO_OK);
    CHECK(std::memcmp(a.data, ref.surface_points.data(), 64 * 3 * sizeof(float)) == 0);

    nemo_outputs* out = nullptr;
    REQUIRE(nemo_decode(m, &obj, 1, &im, 1, nullptr, &out) == NEMO_OK);
    const nemo::DecodedMaps maps = engine.decode(ref, std::span(&img, 1));
    REQUIRE(nemo_outputs_get(out, NEMO_MAP_CONF, &a) == NEMO_OK);
    REQUIRE(a.rank == 3);
    CHECK(std::memcmp(a.data, maps.conf.data(), maps.conf.numel() * sizeof(float)) == 0);

    // point_encoder and update_nemo: features_3d_updated = features_3d + PE(surface).
    nemo_object* updated = nullptr;
    REQUIRE(nemo_model_update_nemo(m, obj, 0, &updated) == NEMO_OK);
    nemo_array f{}, g{}, s{};
    REQUIRE(nemo_object_get(updated, NEMO_FEATURES_3D_UPDATED, &f) == NEMO_OK);
    REQUIRE(nemo_object_get(obj, NEMO_FEATURES_3D_UPDATED, &g) == NEMO_OK);
    CHECK(std::memcmp(f.data, g.data, size_t(f.shape[0] * f.shape[1]) * sizeof(float)) == 0);
    REQUIRE(nemo_object_get(obj, NEMO_SURFACE_POINTS, &s) == NEMO_OK);
    std::vector<float> pe(size_t(f.shape[0] * f.shape[1]));
    REQUIRE(nemo_model_point_encoder(m, s.data, s.shape[0], pe.data()) == NEMO_OK);
    REQUIRE(nemo_object_get(obj, NEMO_FEATURES_3D, &g) == NEMO_OK);
    for (size_t i = 0; i < pe.size(); ++i) REQUIRE(f.data[i] == g.data[i] + pe[i]);
    nemo_object_free(updated);
    nemo_outputs_free(out);
    nemo_object_free(obj);
    nemo_model_free(m);
}

TEST_CASE("api: messages and a model's thread count are per calling thread", "[api]") {
    // Models of 1 and 3 threads used at once from two threads: inside each call (the
    // detection's progress callback runs there) OpenMP uses the model's count, and the
    // calling thread's own count is back afterwards.
    Picture p(48, 48);
    nemo_model* models[2] = {load(1), load(3)};
    nemo_object* obj = encode(models[0], p, 32);
    int seen[2] = {-1, -1}, after[2] = {-1, -1};
    std::string message[2];
    auto run = [&](int i) {
        omp_set_num_threads(2);
        nemo_detect_params dp;
        nemo_detect_params_init(&dp);
        dp.min_area = 0;
        dp.progress = [](int, int, void* user) { *static_cast<int*>(user) = omp_get_max_threads(); };
        dp.user = &seen[i];
        nemo_detection* det = nullptr;
        const nemo_status s = nemo_model_detect(models[i], obj, &p.image, &dp, 0, &det);
        after[i] = omp_get_max_threads();
        nemo_detection_free(det);
        // An error of this thread only.
        nemo_model_get_info(nullptr, nullptr);
        message[i] = nemo_last_error();
        return s;
    };
    nemo_status st[2];
    std::thread t0([&] { st[0] = run(0); }), t1([&] { st[1] = run(1); });
    t0.join();
    t1.join();
#if NEMO_WITH_OPENCV
    CHECK(st[0] == NEMO_OK);
    CHECK(st[1] == NEMO_OK);
    CHECK(seen[0] == 1);
    CHECK(seen[1] == 3);
#endif
    CHECK(after[0] == 2);
    CHECK(after[1] == 2);
    CHECK(message[0].find("model is NULL") != std::string::npos);
    CHECK(std::string(nemo_last_error()).find("model is NULL") == std::string::npos);
    nemo_object_free(obj);
    nemo_model_free(models[0]);
    nemo_model_free(models[1]);
}

TEST_CASE("api: the C++ face throws the library's message", "[api]") {
    using namespace nemo::api;
    const Model m = Model::load(kWeights, LoadOptions(NEMO_PRECISION_F32, 1));
    CHECK(m.info().width > 0);
    CHECK(m.info().threads == 1);
    try {
        (void)Model::load("/nonexistent.safetensors");
        FAIL("no exception");
    } catch (const Error& e) {
        CHECK(e.status() == NEMO_ERROR_FAILED);
        CHECK(std::string(e.what()).find("/nonexistent.safetensors") != std::string::npos);
    }
    Picture p(40, 40);
    const Nemo obj = m.encode(std::span(&p.image, 1), EncodeOptions::random(16));
    CHECK(obj.num_points() == 16);
    const Nemo* both[2] = {&obj, &obj};
    const Outputs out = m.decode(both, std::span(&p.image, 1));
    CHECK(out.rows() == 2);
    CHECK(m.concat(both).num_points() == 32);
}

TEST_CASE("api: the official loaders' input is the engine's, bit for bit", "[api]") {
    using namespace nemo::api;
    nemo::RgbImage img{37, 23, std::vector<uint8_t>(37 * 23 * 3)};
    for (size_t i = 0; i < img.pixels.size(); ++i) img.pixels[i] = uint8_t((i * 7919) % 251);
    const auto same = [](const LoadedImage& got, const nemo::RgbImage& want) {
        const nemo::Tensor t = nemo::image_to_tensor(want);
        REQUIRE(got.height() == t.size(0));
        REQUIRE(got.width() == t.size(1));
        return std::memcmp(got.data(), t.data(), t.numel() * sizeof(float)) == 0;
    };
    const uint8_t* px = img.pixels.data();
    CHECK(same(official_image(px, 23, 37, 16), nemo::file_input(img, 16)));
    CHECK(same(official_image(px, 23, 37, 29, OfficialOptions::centre()), nemo::frame_input(img, 29)));
    CHECK(same(official_image(px, 23, 37, 12, OfficialOptions::box(30, -4, 11)),
               nemo::box_input(img, 30, -4, 11, 12)));
    const std::string scene = kDemo + "scene.png";
    CHECK(same(official_image(scene, 64, OfficialOptions::box(66, 76, 61)),
               nemo::box_input(nemo::load_image(scene), 66, 76, 61, 64)));
    // NULL options: the whole image; a bad argument leaves *rgb alone, before any work.
    float* rgb = nullptr;
    REQUIRE(nemo_image_load_official(scene.c_str(), 64, nullptr, &rgb) == NEMO_OK);
    CHECK(same(LoadedImage(rgb, 64, 64), nemo::file_input(nemo::load_image(scene), 64)));
    rgb = nullptr;
    CHECK(nemo_image_official(px, 23, 37, 0, nullptr, &rgb) == NEMO_ERROR_ARGUMENT);
    CHECK(has("nemo_image_official: side is 0"));
    CHECK(nemo_image_official(px, 0, 37, 8, nullptr, &rgb) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_image_official(nullptr, 23, 37, 8, nullptr, &rgb) == NEMO_ERROR_ARGUMENT);
    OfficialOptions bad = OfficialOptions::box(0, 0, 0);
    CHECK(nemo_image_official(px, 23, 37, 8, &bad, &rgb) == NEMO_ERROR_ARGUMENT);
    CHECK(has("options.box_side is 0"));
    bad = OfficialOptions::box(int64_t(1) << 40, 0, 5);
    CHECK(nemo_image_official(px, 23, 37, 8, &bad, &rgb) == NEMO_ERROR_ARGUMENT);
    bad.crop = nemo_official_crop(7);
    CHECK(nemo_image_load_official("/nonexistent.png", 8, &bad, &rgb) == NEMO_ERROR_ARGUMENT);
    CHECK(has("options.crop is 7"));
    CHECK(nemo_image_load_official("/nonexistent.png", 8, nullptr, &rgb) == NEMO_ERROR_FAILED);
    CHECK(has("/nonexistent.png"));
    CHECK(rgb == nullptr);
}

#if NEMO_WITH_OPENCV
TEST_CASE("api: detection and its poses are the engine's", "[api]") {
    nemo_model* m = load();
    const nemo::Model engine = nemo::Model::load(kWeights);
    const nemo::Tensor scene = nemo::image_to_tensor(nemo::load_image(kDemo + "scene.png"));
    const nemo::Tensor tmpl = nemo::image_to_tensor(nemo::load_image(kDemo + "templates/template_0.png"));
    const nemo_image im = {scene.data(), scene.size(0), scene.size(1)};
    const nemo_image tm = {tmpl.data(), tmpl.size(0), tmpl.size(1)};
    nemo_encode_options eo;
    nemo_encode_options_init(&eo);
    eo.num_points = 100;
    nemo_object* obj = nullptr;
    REQUIRE(nemo_model_encode(m, &tm, 1, &eo, &obj) == NEMO_OK);
    const nemo::NemoObject ref = engine.encode(std::span(&tmpl, 1), 100, 0);

    nemo_detect_params dp;
    nemo_detect_params_init(&dp);
    dp.min_area = 16;  // the small scene's object
    nemo_detection* det = nullptr;
    REQUIRE(nemo_model_detect(m, obj, &im, &dp, 0, &det) == NEMO_OK);
    const nemo::geometry::DecodeFn decode = [&](const std::vector<nemo::Tensor>& crops) {
        const nemo::DecodedMaps maps = engine.decode(ref, crops);
        std::vector<nemo::geometry::DecodedMaps> out;
        for (int64_t i = 0; i < int64_t(crops.size()); ++i)
            out.push_back({maps.pts3d[i], maps.conf[i], maps.mask[i], maps.mask_full[i]});
        return out;
    };
    nemo::geometry::DetectParams gp;
    gp.min_area = 16;
    const nemo::geometry::Detection want = nemo::geometry::detect(scene, decode, gp);
    REQUIRE(!want.instances.empty());
    REQUIRE(nemo_detection_count(det) == want.instances.size());
    nemo_array a{};
    REQUIRE(nemo_detection_get(det, NEMO_DETECTION_AMODAL_CONF, &a) == NEMO_OK);
    CHECK(std::memcmp(a.data, want.amodal_conf.data(), want.amodal_conf.numel() * sizeof(float)) == 0);
    for (size_t i = 0; i < want.instances.size(); ++i) {
        nemo_instance in;
        nemo_instance_init(&in);
        REQUIRE(nemo_detection_instance(det, i, &in) == NEMO_OK);
        CHECK(in.score == want.instances[i].score);
        CHECK(in.box.x1 == want.instances[i].box.x1);
    }
    const nemo::geometry::Intrinsics K{156.2, 156.2, 80, 80};
    nemo_intrinsics k = {K.fx, K.fy, K.cx, K.cy};
    nemo_pose_params pp;
    REQUIRE(nemo_model_pose_params(m, &pp) == NEMO_OK);
    pp.min_points = 6;  // so that PnP runs on the bundled model's few confident pixels
    pp.conf_threshold = 1.0;
    nemo::geometry::PoseParams gpp;
    gpp.conf_threshold = 1.0;
    gpp.min_points = 6;
    const auto want_poses = nemo::geometry::instance_poses(scene, want.instances, decode, K, gpp);
    std::vector<nemo_pose> poses(want_poses.size());
    for (auto& p : poses) nemo_pose_init(&p);
    nemo_outputs* maps = nullptr;
    nemo_pose_options po;
    nemo_pose_options_init(&po);
    po.K = &k;
    po.params = &pp;
    REQUIRE(nemo_model_detection_poses(m, obj, &im, det, &po, poses.data(), &maps) == NEMO_OK);
    REQUIRE(want_poses[0].valid_points >= 6);  // PnP ran
    for (size_t i = 0; i < poses.size(); ++i) {
        CHECK(poses[i].ok == want_poses[i].ok);
        CHECK(poses[i].valid_points == want_poses[i].valid_points);
        CHECK(std::string(poses[i].reason) == want_poses[i].reason);
        CHECK(std::memcmp(poses[i].T, want_poses[i].T.data(), sizeof poses[i].T) == 0);
    }
    int64_t rows = -1, side = -1;
    REQUIRE(nemo_outputs_size(maps, &rows, &side) == NEMO_OK);
    CHECK(rows == int64_t(poses.size()));
    const nemo_image other = {tmpl.data(), tmpl.size(0), tmpl.size(1) - 1};  // not the scene
    CHECK(nemo_model_detection_poses(m, obj, &other, det, &po, poses.data(), nullptr) ==
          NEMO_ERROR_ARGUMENT);
    nemo_outputs_free(maps);
    nemo_detection_free(det);
    nemo_object_free(obj);
    nemo_model_free(m);
}
#endif

TEST_CASE("api: sample points, depth and fingerprints are read as the engine reads them", "[api]") {
    namespace fs = std::filesystem;
    const fs::path dir = fs::path(NEMO_BUILD_DIR) / ("test_api_files." + std::to_string(::getpid()));
    fs::create_directories(dir);
    const std::string pts = (dir / "points.safetensors").string(), png = (dir / "depth.png").string();
    {
        nemo::weights::SafeTensorsWriter w;
        w.add("sample_points", nemo::Tensor::from({3, 3}, std::vector<float>{0, 1, 2, 3, 4, 5, 6, 7, 0.5f}));
        w.write(pts);
    }
    std::vector<uint16_t> raw(5 * 7);
    for (size_t i = 0; i < raw.size(); ++i) raw[i] = uint16_t(1000 + 37 * i);
    test_util::write_png16(png, 7, 5, raw);

    float* p = nullptr;
    int64_t n = 0, h = 0, w = 0;
    REQUIRE(nemo_sample_points_load(pts.c_str(), &p, &n) == NEMO_OK);
    REQUIRE(n == 3);
    CHECK(p[8] == 0.5f);
    nemo_free(p);
    CHECK(nemo::api::load_sample_points(pts).size() == 9);
    REQUIRE(nemo_depth_load(png.c_str(), 0.001, &p, &h, &w) == NEMO_OK);
    const nemo::Tensor ref = nemo::load_depth_png(png, 0.001);
    REQUIRE(h == 5);
    REQUIRE(w == 7);
    CHECK(std::memcmp(p, ref.data(), 35 * sizeof(float)) == 0);
    nemo_free(p);
    CHECK(nemo::api::file_fingerprint(kWeights) ==
          nemo::weights::SafeTensorsFile::open(kWeights).fingerprint());

    // Bad arguments and files.
    char small[8];
    CHECK(nemo_file_fingerprint(kWeights.c_str(), small, sizeof small) == NEMO_ERROR_ARGUMENT);
    CHECK(has("needs 17 bytes"));
    CHECK(nemo_file_fingerprint(png.c_str(), small, sizeof small) == NEMO_ERROR_FAILED);
    CHECK(nemo_depth_load(png.c_str(), 0, &p, &h, &w) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_depth_load(png.c_str(), NAN, &p, &h, &w) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_depth_load(nullptr, 0.001, &p, &h, &w) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_depth_load(pts.c_str(), 0.001, &p, &h, &w) == NEMO_ERROR_FAILED);
    CHECK(nemo_sample_points_load(png.c_str(), &p, &n) == NEMO_ERROR_FAILED);
    CHECK(nemo_sample_points_load(kWeights.c_str(), &p, &n) == NEMO_ERROR_FAILED);
    CHECK(has("sample_points"));
    CHECK(nemo_sample_points_load(pts.c_str(), nullptr, &n) == NEMO_ERROR_ARGUMENT);
    fs::remove_all(dir);
}

#if NEMO_WITH_OPENCV
TEST_CASE("api: reconstruction is the engine's", "[api]") {
    nemo_model* m = load();
    const nemo::Model engine = nemo::Model::load(kWeights);
    std::vector<nemo::Tensor> imgs;
    for (const char* f : {"templates/template_3.png", "scene.png"})
        imgs.push_back(nemo::image_to_tensor(nemo::load_image(kDemo + f)));
    std::vector<nemo_image> views;
    for (const auto& t : imgs) views.push_back({t.data(), t.size(0), t.size(1)});
    const Picture pic(64, 64);
    nemo_object* obj = encode(m, pic, 80);
    const nemo::Tensor pt = nemo::Tensor::from({64, 64, 3}, pic.rgb);
    const nemo::NemoObject ref = engine.encode(std::span(&pt, 1), 80, 0);
    const nemo::geometry::Intrinsics K{94.7, 94.7, 29.9, 34.0};
    const nemo_intrinsics k{K.fx, K.fy, K.cx, K.cy};
    nemo_pose_params pp;
    REQUIRE(nemo_model_pose_params(m, &pp) == NEMO_OK);
    pp.conf_threshold = 0;
    pp.min_points = 6;
    pp.ransac_iterations = 50;
    nemo::geometry::PoseParams gp;
    gp.conf_threshold = 0;
    gp.min_points = 6;
    gp.ransac_iterations = 50;
    const int64_t S = engine.image_size();
    const nemo::DecodedMaps maps = engine.decode(ref, imgs);
    std::vector<nemo::geometry::ReconstructView> rv;
    std::vector<nemo_box> boxes;
    for (size_t i = 0; i < imgs.size(); ++i) {
        const auto [x0, y0, x1, y1] = nemo::center_crop_square(imgs[i].size(0), imgs[i].size(1), S);
        const int64_t r = int64_t(i);
        rv.push_back({{maps.pts3d[r], maps.conf[r], maps.mask[r], maps.mask_full[r]},
                      nemo::resize_and_crop(imgs[i], S), {x0, y0, x1, y1}, K});
        boxes.push_back({x0, y0, x1, y1});
    }
    const nemo::geometry::Reconstruction want = nemo::geometry::reconstruct(rv, gp);
    REQUIRE(want.cloud.size() > 0);
    nemo_pose_options po;
    nemo_pose_options_init(&po);
    po.K = &k;
    po.params = &pp;
    {
        nemo_reconstruction* rec = nullptr;
        REQUIRE(nemo_model_reconstruct(m, obj, views.data(), views.size(), boxes.data(), &po, &rec) == NEMO_OK);
        nemo_array xyz{};
        const uint8_t* rgb = nullptr;
        REQUIRE(nemo_reconstruction_points(rec, &xyz, &rgb) == NEMO_OK);
        REQUIRE(xyz.shape[0] == int64_t(want.cloud.size()));
        CHECK(std::memcmp(xyz.data, want.cloud.xyz.data(), want.cloud.xyz.size() * sizeof(float)) == 0);
        CHECK(std::memcmp(rgb, want.cloud.rgb.data(), want.cloud.rgb.size()) == 0);
        REQUIRE(nemo_reconstruction_view_count(rec) == 2);
        for (size_t i = 0; i < 2; ++i) {
            nemo_pose pose;
            nemo_pose_init(&pose);
            int64_t points = -1;
            REQUIRE(nemo_reconstruction_view(rec, i, &pose, &points) == NEMO_OK);
            CHECK(points == want.views[i].points);
            CHECK(pose.ok == want.views[i].pose.ok);
            CHECK(std::memcmp(pose.T, want.views[i].pose.T.data(), sizeof pose.T) == 0);
        }
        nemo_reconstruction_free(rec);
    }
    // Without intrinsics: the same points, no poses.
    nemo_reconstruction* rec = nullptr;
    nemo_pose_options no_k = po;
    no_k.K = nullptr;
    REQUIRE(nemo_model_reconstruct(m, obj, views.data(), views.size(), nullptr, &no_k, &rec) == NEMO_OK);
    nemo_array xyz{};
    REQUIRE(nemo_reconstruction_points(rec, &xyz, nullptr) == NEMO_OK);
    CHECK(std::memcmp(xyz.data, want.cloud.xyz.data(), want.cloud.xyz.size() * sizeof(float)) == 0);
    nemo_pose pose;
    nemo_pose_init(&pose);
    int64_t points = 0;
    REQUIRE(nemo_reconstruction_view(rec, 1, &pose, &points) == NEMO_OK);
    CHECK(pose.ok == 0);
    CHECK(std::string(pose.reason) == "no intrinsics given");

    // Mistakes.
    CHECK(nemo_reconstruction_view(rec, 2, &pose, &points) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_reconstruction_view(rec, 0, nullptr, &points) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_reconstruction_points(reinterpret_cast<nemo_reconstruction*>(obj), &xyz, nullptr) ==
          NEMO_ERROR_ARGUMENT);
    CHECK(nemo_reconstruction_view_count(nullptr) == 0);
    nemo_reconstruction_free(rec);
    nemo_reconstruction* none = nullptr;
    CHECK(nemo_model_reconstruct(m, obj, views.data(), 0, nullptr, &po, &none) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_model_reconstruct(m, nullptr, views.data(), 1, nullptr, &po, &none) == NEMO_ERROR_ARGUMENT);
    nemo_box bad = boxes[0];
    bad.x1 = NAN;
    CHECK(nemo_model_reconstruct(m, obj, views.data(), 1, &bad, &po, &none) == NEMO_ERROR_ARGUMENT);
    nemo_pose_params short_pp = pp;
    short_pp.struct_size = 2;
    nemo_pose_options short_po = po;
    short_po.params = &short_pp;
    CHECK(nemo_model_reconstruct(m, obj, views.data(), 1, nullptr, &short_po, &none) == NEMO_ERROR_ARGUMENT);
    short_po = po;
    short_po.force = 2;
    CHECK(nemo_model_reconstruct(m, obj, views.data(), 1, nullptr, &short_po, &none) == NEMO_ERROR_ARGUMENT);
    CHECK(has("options.force is 2"));
    CHECK(none == nullptr);
    nemo_object_free(obj);
    nemo_model_free(m);
}

TEST_CASE("api: ICP with depth is the engine's", "[api]") {
    // A curved patch z = 0.5 (x^2 + y^2) seen by a crop, PnP's pose 10 % too far, depth of the
    // patch where it really is: ICP runs, and the API's result is geometry's bit for bit.
    constexpr int64_t S = 32;
    const nemo::geometry::Box box{16, 8, 80, 72};
    const nemo::geometry::Intrinsics K{120, 120, 48, 40};
    std::vector<float> pts(S * S * 3), conf(S * S, 2.0f), mask(S * S, 1.0f);
    for (int64_t v = 0; v < S; ++v)
        for (int64_t u = 0; u < S; ++u) {
            const double x = (u - S / 2.0) / S * 0.4, y = (v - S / 2.0) / S * 0.4;
            float* p = &pts[size_t((v * S + u) * 3)];
            p[0] = float(x);
            p[1] = float(y);
            p[2] = float(0.5 * (x * x + y * y));
        }
    std::vector<float> depth(96 * 80);
    for (int64_t y = 0; y < 80; ++y)
        for (int64_t x = 0; x < 96; ++x) {
            const double X = (x - K.cx) / K.fx, Y = (y - K.cy) / K.fy;
            depth[size_t(y * 96 + x)] = float(1.0 + 0.5 * (X * X + Y * Y));
        }
    nemo::geometry::PoseResult pnp;
    pnp.ok = true;
    pnp.T[11] = 1.1;
    nemo_pose p;
    nemo_pose_init(&p);
    p.ok = 1;
    p.T[11] = 1.1;
    const nemo_box b{box.x0, box.y0, box.x1, box.y1};
    const nemo_intrinsics k{K.fx, K.fy, K.cx, K.cy};
    const nemo_depth d{depth.data(), 80, 96};
    nemo_pose_params pp;
    nemo_pose_params_init(&pp);
    pp.conf_threshold = 1;
    nemo::geometry::PoseParams gp;
    gp.conf_threshold = 1;
    const nemo::Tensor P = nemo::Tensor::from({S, S, 3}, pts), C = nemo::Tensor::from({S, S}, conf),
                       M = nemo::Tensor::from({S, S}, mask), D = nemo::Tensor::from({80, 96}, depth);
    const nemo::geometry::DecodedMaps maps{P, C, M, nemo::Tensor()};
    // The refinement's inputs as a caller fills them.
    const auto input = [](const nemo_box& bx, const nemo_intrinsics& kx, const nemo_pose* pn,
                          const nemo_depth& dx, const float* points, int64_t n,
                          const nemo_pose_params& px, const nemo_icp_params* ix) {
        nemo_refine_input in;
        nemo_refine_input_init(&in);
        in.box = bx;
        in.K = kx;
        in.pnp = pn;
        in.depth = dx;
        in.points = points;
        in.num_points = n;
        in.params = &px;
        in.icp = ix;
        return in;
    };
    for (const nemo_icp_source source : {NEMO_ICP_SOURCE_POINTMAP, NEMO_ICP_SOURCE_NEMO}) {
        nemo_icp_params ip;
        nemo_icp_params_init(&ip);
        ip.source = source;
        const bool from_nemo = source == NEMO_ICP_SOURCE_NEMO;
        nemo_icp_result r;
        nemo_icp_result_init(&r);
        const nemo_refine_input in =
            input(b, k, &p, d, from_nemo ? pts.data() : nullptr, from_nemo ? S * S : 0, pp, &ip);
        REQUIRE(nemo_pose_refine(pts.data(), conf.data(), mask.data(), S, &in, &r) == NEMO_OK);
        const nemo::geometry::IcpResult want = nemo::geometry::refine_crop_pose(
            pnp, maps, box, K, D, from_nemo ? nemo::geometry::IcpSource::nemo : nemo::geometry::IcpSource::pointmap,
            P.reshape(std::vector<int64_t>{S * S, 3}), gp);
        INFO(want.reason);
        REQUIRE(want.iterations >= 1);  // ICP ran
        CHECK(r.ok == want.ok);
        CHECK(std::memcmp(r.T, want.T.data(), sizeof r.T) == 0);
        CHECK(r.scale == want.scale);
        CHECK(r.inliers == want.inliers);
        CHECK(r.correspondences == want.correspondences);
        CHECK(r.target_points == want.target_points);
        CHECK(r.inlier_rmse == want.inlier_rmse);
        CHECK(r.iterations == want.iterations);
        CHECK(std::string(r.reason) == want.reason);
    }

    // Mistakes: null pointers, sizes, NaN, a NeMO source without points, out-of-range params.
    nemo_icp_params ip;
    nemo_icp_params_init(&ip);
    nemo_icp_result r;
    nemo_icp_result_init(&r);
    const auto run = [&](const nemo_depth* dd, const nemo_pose* pn, const nemo_icp_params* ipp) {
        const nemo_refine_input in = input(b, k, pn, *dd, pts.data(), S * S, pp, ipp);
        return nemo_pose_refine(pts.data(), conf.data(), mask.data(), S, &in, &r);
    };
    CHECK(run(&d, &p, &ip) == NEMO_OK);
    CHECK(run(&d, &p, nullptr) == NEMO_OK);  // the default ICP parameters
    const nemo_depth no_data{nullptr, 80, 96};
    CHECK(run(&no_data, &p, &ip) == NEMO_ERROR_ARGUMENT);
    CHECK(run(&d, nullptr, &ip) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_pose_refine(pts.data(), conf.data(), mask.data(), S, nullptr, &r) == NEMO_ERROR_ARGUMENT);
    CHECK(has("input is NULL"));
    const nemo_depth empty{depth.data(), 0, 96};
    CHECK(run(&empty, &p, &ip) == NEMO_ERROR_ARGUMENT);
    nemo_pose nan_pose = p;
    nan_pose.T[3] = NAN;
    CHECK(run(&d, &nan_pose, &ip) == NEMO_ERROR_ARGUMENT);
    // An enum field the caller filled with a value outside it (its bytes, as a C caller may).
    nemo_icp_params bad = ip;
    const int seven = 7;
    std::memcpy(&bad.source, &seven, sizeof seven);
    CHECK(run(&d, &p, &bad) == NEMO_ERROR_ARGUMENT);
    nemo_load_options lo;
    nemo_load_options_init(&lo);
    std::memcpy(&lo.precision, &seven, sizeof seven);
    nemo_model* none_model = nullptr;
    CHECK(nemo_model_load(kWeights.c_str(), &lo, &none_model) == NEMO_ERROR_ARGUMENT);
    CHECK(has("options.precision is 7 (-1 default, 0 f32, 1 bf16 or 2 int8)"));
    bad = ip;
    bad.max_scale_change = 1;
    CHECK(run(&d, &p, &bad) == NEMO_ERROR_ARGUMENT);
    bad = ip;
    bad.struct_size = sizeof bad + 8;
    CHECK(run(&d, &p, &bad) == NEMO_ERROR_ARGUMENT);
    const nemo_refine_input no_points = input(b, k, &p, d, nullptr, 0, pp, &ip);
    CHECK(nemo_pose_refine(pts.data(), conf.data(), mask.data(), S, &no_points, &r) == NEMO_ERROR_ARGUMENT);
    CHECK(has("NEMO_ICP_SOURCE_POINTMAP"));
    CHECK(nemo_pose_refine(pts.data(), conf.data(), nullptr, S, &no_points, &r) == NEMO_ERROR_ARGUMENT);
    // A PnP pose that is not ok is an outcome, not an error.
    nemo_pose failed;
    nemo_pose_init(&failed);
    REQUIRE(run(&d, &failed, &ip) == NEMO_OK);
    CHECK(r.ok == 0);
    CHECK(std::string(r.reason) == "no PnP pose to refine");

    // The handle form on decoded rows: the same as geometry on the row's maps.
    nemo_model* m = load();
    const nemo::Tensor img = nemo::image_to_tensor(nemo::load_image(kDemo + "templates/template_3.png"));
    const nemo_image im = {img.data(), img.size(0), img.size(1)};
    const nemo::Model engine = nemo::Model::load(kWeights);
    const Picture pic(64, 64);
    nemo_object* obj = encode(m, pic, 80);
    const nemo::Tensor pt = nemo::Tensor::from({64, 64, 3}, pic.rgb);
    const nemo::NemoObject ref = engine.encode(std::span(&pt, 1), 80, 0);
    nemo_outputs* out = nullptr;
    REQUIRE(nemo_decode(m, &obj, 1, &im, 1, nullptr, &out) == NEMO_OK);
    std::vector<float> flat(size_t(img.size(0) * img.size(1)), 0.8f);
    const nemo_depth dd{flat.data(), img.size(0), img.size(1)};
    const nemo_box whole{0, 0, double(img.size(1)), double(img.size(0))};
    const nemo_intrinsics kk{94.7, 94.7, 29.9, 34.0};
    nemo_pose_init(&p);
    p.ok = 1;
    p.T[11] = 0.9;
    pnp.T[11] = 0.9;
    nemo_refine_input rin = input(whole, kk, &p, dd, nullptr, 0, pp, &ip);
    rin.nemo = obj;
    REQUIRE(nemo_outputs_refine_pose(out, 0, &rin, &r) == NEMO_OK);
    const nemo::DecodedMaps om = engine.decode(ref, std::span(&img, 1));
    const nemo::geometry::IcpResult want = nemo::geometry::refine_crop_pose(
        pnp, {om.pts3d[0], om.conf[0], om.mask[0], om.mask_full[0]}, {whole.x0, whole.y0, whole.x1, whole.y1},
        {kk.fx, kk.fy, kk.cx, kk.cy}, nemo::Tensor::from({img.size(0), img.size(1)}, flat),
        nemo::geometry::IcpSource::nemo, ref.surface_points, gp);
    CHECK(r.ok == want.ok);
    CHECK(r.target_points == want.target_points);
    CHECK(std::memcmp(r.T, want.T.data(), sizeof r.T) == 0);
    CHECK(std::string(r.reason) == want.reason);
    CHECK(nemo_outputs_refine_pose(out, 1, &rin, &r) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_outputs_refine_pose(reinterpret_cast<nemo_outputs*>(obj), 0, &rin, &r) == NEMO_ERROR_ARGUMENT);
    rin.nemo = nullptr;
    CHECK(nemo_outputs_refine_pose(out, 0, &rin, &r) == NEMO_ERROR_ARGUMENT);
    rin.struct_size = 4;
    CHECK(nemo_outputs_refine_pose(out, 0, &rin, &r) == NEMO_ERROR_ARGUMENT);
    nemo_outputs_free(out);
    nemo_object_free(obj);
    nemo_model_free(m);
}

TEST_CASE("api: the ViT's tokens are the backbone's", "[api]") {
    nemo_model* m = load();
    const nemo::Model engine = nemo::Model::load(kWeights);
    nemo_model_info info;
    nemo_model_info_init(&info);
    REQUIRE(nemo_model_get_info(m, &info) == NEMO_OK);
    CHECK(info.patch == engine.backbone().patch_size());
    CHECK(info.vit_width == engine.backbone().width());
    const int64_t side = 2 * info.patch, g = 2;
    std::mt19937 rng(5);
    std::normal_distribution<float> nd;
    std::vector<float> x(size_t(3 * side * side * 3));
    for (float& v : x) v = nd(rng);
    std::vector<float> out(size_t(3 * g * g * info.vit_width), -1.f);
    REQUIRE(nemo_model_vit_tokens(m, x.data(), 3, side, out.data()) == NEMO_OK);
    const nemo::Tensor want = engine.backbone().vit_tokens(nemo::Tensor::from({3, side, side, 3}, x));
    REQUIRE(want.numel() == int64_t(out.size()));
    CHECK(std::memcmp(out.data(), want.data(), out.size() * sizeof(float)) == 0);
    CHECK(nemo_model_vit_tokens(m, x.data(), 3, side + 1, out.data()) == NEMO_ERROR_ARGUMENT);
    CHECK(has("a multiple of the patch"));
    CHECK(nemo_model_vit_tokens(m, x.data(), 0, side, out.data()) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_model_vit_tokens(m, nullptr, 3, side, out.data()) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_model_vit_tokens(m, x.data(), 3, side, nullptr) == NEMO_ERROR_ARGUMENT);
    nemo_model_free(m);
}

TEST_CASE("api: alignment and axis-angle rotations are the engine's", "[api]") {
    // Estimates and their ground truth under a known correction.
    std::vector<nemo::geometry::Pose4> est, gt;
    nemo::geometry::Alignment truth;
    truth.scale = 40;
    truth.r = {0.3, -0.2, 0.5};
    truth.R = nemo::geometry::axis_angle_to_rotation(truth.r);
    truth.t = {0.05, -0.02, 0.1};
    for (int i = 0; i < 7; ++i) {
        const auto R = nemo::geometry::axis_angle_to_rotation({0.4 * i, 1.0 - 0.3 * i, 0.2});
        nemo::geometry::Pose4 T{R[0], R[1], R[2], 0.1 * i, R[3], R[4], R[5], -0.05, R[6], R[7], R[8], 2.0 + 0.1 * i,
                                0, 0, 0, 1};
        est.push_back(T);
        gt.push_back(nemo::geometry::apply_alignment(truth, T));
    }
    nemo::geometry::AlignParams gp;
    gp.iterations = 200;
    const nemo::geometry::Alignment want = nemo::geometry::align_poses(est, gt, gp);
    nemo_align_params ap;
    nemo_align_params_init(&ap);
    ap.iterations = 200;
    nemo_alignment a;
    nemo_alignment_init(&a);
    std::vector<int> used(est.size(), -1);
    REQUIRE(nemo_align_poses(est[0].data(), gt[0].data(), est.size(), &ap, &a, used.data()) == NEMO_OK);
    CHECK(a.scale == want.scale);
    CHECK(a.loss == want.loss);
    CHECK(std::memcmp(a.R, want.R.data(), sizeof a.R) == 0);
    CHECK(std::memcmp(a.t, want.t.data(), sizeof a.t) == 0);
    REQUIRE(a.num_used == int(want.used.size()));
    for (size_t i = 0; i < want.used.size(); ++i) CHECK(used[i] == want.used[i]);
    double T[16];
    REQUIRE(nemo_alignment_apply(&a, est[2].data(), T) == NEMO_OK);
    const nemo::geometry::Pose4 T2 = nemo::geometry::apply_alignment(want, est[2]);
    CHECK(std::memcmp(T, T2.data(), sizeof T) == 0);
    // The C++ face.
    std::vector<double> fe, fg;
    for (size_t i = 0; i < est.size(); ++i) {
        fe.insert(fe.end(), est[i].begin(), est[i].end());
        fg.insert(fg.end(), gt[i].begin(), gt[i].end());
    }
    nemo::api::AlignParams cp;
    cp.iterations = 200;
    const nemo::api::Alignment ca = nemo::api::align_poses(fe, fg, cp);
    CHECK(ca.used == want.used);
    CHECK(nemo::api::apply_alignment(ca, est[2]) == T2);
    CHECK(nemo::api::axis_angle_to_rotation({0.3, -0.2, 0.5}) == truth.R);

    // Mistakes.
    CHECK(nemo_align_poses(est[0].data(), gt[0].data(), 0, &ap, &a, nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_align_poses(nullptr, gt[0].data(), 1, &ap, &a, nullptr) == NEMO_ERROR_ARGUMENT);
    nemo_align_params bad = ap;
    bad.k = 0;
    CHECK(nemo_align_poses(est[0].data(), gt[0].data(), est.size(), &bad, &a, nullptr) == NEMO_ERROR_ARGUMENT);
    bad = ap;
    bad.learning_rate = INFINITY;
    CHECK(nemo_align_poses(est[0].data(), gt[0].data(), est.size(), &bad, &a, nullptr) == NEMO_ERROR_ARGUMENT);
    std::vector<nemo::geometry::Pose4> nan_gt = gt;
    nan_gt[3][5] = NAN;
    CHECK(nemo_align_poses(est[0].data(), nan_gt[0].data(), est.size(), &ap, &a, nullptr) == NEMO_ERROR_ARGUMENT);
    nemo_alignment short_a = a;
    short_a.struct_size = 4;
    CHECK(nemo_align_poses(est[0].data(), gt[0].data(), est.size(), &ap, &short_a, nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_alignment_apply(&a, est[2].data(), nullptr) == NEMO_ERROR_ARGUMENT);
    const double nan_r[3] = {0, NAN, 0};
    double R[9];
    CHECK(nemo_axis_angle_to_rotation(nan_r, R) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_axis_angle_to_rotation(nullptr, R) == NEMO_ERROR_ARGUMENT);
}
#endif

#if NEMO_WITH_OPENCV
TEST_CASE("api: detection window counts and mesh poses are the engine's", "[api]") {
    nemo::geometry::DetectParams gp;
    gp.window_divisors = {1, 3};
    gp.stride_divisor = 4;
    nemo_detect_params dp;
    nemo_detect_params_init(&dp);
    dp.window_divisors[1] = 3;
    dp.stride_divisor = 4;
    size_t n = 0;
    REQUIRE(nemo_detect_window_count(97, 131, &dp, &n) == NEMO_OK);
    CHECK(n == nemo::geometry::window_layout(97, 131, gp).size());
    CHECK(nemo::api::detect_window_count(160, 160) ==
          nemo::geometry::window_layout(160, 160, nemo::geometry::DetectParams{}).size());
    CHECK(nemo_detect_window_count(0, 131, &dp, &n) == NEMO_ERROR_ARGUMENT);
    dp.num_window_divisors = 0;
    CHECK(nemo_detect_window_count(97, 131, &dp, &n) == NEMO_ERROR_ARGUMENT);

    // A NeMO of four points made from arrays (no model needed).
    std::vector<float> xyz = {0.1f, 0, 0, 0, 0.1f, 0, 0, 0, 0.1f, 0.1f, 0.1f, 0}, f8(4 * 8, 0.5f),
                       d1(4, 0.1f), grad = {1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 0, 0};
    nemo_object_arrays arrays;
    nemo_object_arrays_init(&arrays);
    arrays.num_points = 4;
    arrays.width = 8;
    arrays.num_templates = 1;
    arrays.image_size = 64;
    const float* data[NEMO_OBJECT_TENSOR_COUNT] = {xyz.data(), f8.data(), f8.data(), xyz.data(), d1.data(), grad.data()};
    std::copy(data, data + NEMO_OBJECT_TENSOR_COUNT, arrays.data);
    nemo_object* obj = nullptr;
    REQUIRE(nemo_object_create(&arrays, &obj) == NEMO_OK);
    const double T[16] = {0, -1, 0, 0.1, 1, 0, 0, 0.2, 0, 0, 1, 3, 0, 0, 0, 1};
    double out[16];
    CHECK(nemo_object_mesh_pose(obj, T, out) == NEMO_ERROR_ARGUMENT);
    CHECK(has("no mesh_to_nemo"));
    const nemo_similarity s = {{0, 0, 1, 0, 1, 0, -1, 0, 0}, {0.5f, -0.25f, 0.125f}, 0.01f};
    REQUIRE(nemo_object_set_mesh_to_nemo(obj, &s) == NEMO_OK);
    REQUIRE(nemo_object_mesh_pose(obj, T, out) == NEMO_OK);
    nemo::geometry::MeshToNemo f;
    f.scale = s.scale;
    std::copy(s.rotation, s.rotation + 9, f.R.begin());
    std::copy(s.translation, s.translation + 3, f.t.begin());
    nemo::geometry::Pose4 P;
    std::copy(T, T + 16, P.begin());
    const nemo::geometry::Pose4 want = nemo::geometry::mesh_pose(P, f);
    CHECK(std::memcmp(out, want.data(), sizeof out) == 0);
    double bad[16];
    std::copy(T, T + 16, bad);
    bad[7] = NAN;
    CHECK(nemo_object_mesh_pose(obj, bad, out) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_object_mesh_pose(obj, T, nullptr) == NEMO_ERROR_ARGUMENT);
    nemo_object_free(obj);
}
#endif

TEST_CASE("api: a file's header and a weights file's model are the readers'", "[api]") {
    const auto st = nemo::weights::SafeTensorsFile::open(kWeights);
    nemo_file* f = nullptr;
    REQUIRE(nemo_file_open(kWeights.c_str(), &f) == NEMO_OK);
    CHECK(std::string(nemo_file_metadata(f, "format")) == "nemo-model");
    CHECK(nemo_file_metadata(f, "no such key") == nullptr);
    const std::vector<std::string> names = st.names();
    REQUIRE(nemo_file_tensor_count(f) == names.size());
    for (size_t i = 0; i < names.size(); ++i) {
        nemo_tensor_info t;
        nemo_tensor_info_init(&t);
        REQUIRE(nemo_file_tensor(f, i, &t) == NEMO_OK);
        const auto& want = st.info(names[i]);
        CHECK(t.name == names[i]);
        CHECK(std::string(t.dtype) == nemo::weights::dtype_name(want.dtype));
        CHECK(std::vector<int64_t>(t.shape, t.shape + t.rank) == want.shape);
    }
    const auto value = [&](const char* key) {
        const char* v = nullptr;
        REQUIRE(nemo_file_model_value(f, key, &v) == NEMO_OK);
        return std::string(v);
    };
    const auto c = nemo::weights::ModelConfig::from_json(*st.metadata("config"), kWeights);
    const nemo::Model engine = nemo::Model::load(kWeights);
    CHECK(std::stoll(value("width")) == engine.width());
    CHECK(c.img_size / std::stoll(value("patch")) == engine.token_grid());
    // The config is the engine's reading of the file's: it reads back to the same fields.
    const auto back = nemo::weights::ModelConfig::from_json(value("config"), "the API's config");
    CHECK(back.img_size == c.img_size);
    CHECK(back.decoder_layers == c.decoder_layers);
    CHECK(back.head_type == c.head_type);
    CHECK(back.dpt_conf_mode.name == c.dpt_conf_mode.name);
    CHECK(back.dpt_conf_mode.vmax == c.dpt_conf_mode.vmax);
    CHECK(back.to_json() == value("config"));
    CHECK(value("prepacked") == "0");
    CHECK(value("identity") == "the file fingerprint (no checkpoint_id in the metadata)");
    double params = 0;
    for (const auto& n : names) {
        double k = 1;
        for (int64_t d : st.info(n).shape) k *= double(d);
        params += k;
    }
    CHECK(std::stod(value("parameters")) == params);

    // Mistakes, and files of other kinds.
    nemo_tensor_info t;
    nemo_tensor_info_init(&t);
    CHECK(nemo_file_tensor(f, names.size(), &t) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_file_tensor(nullptr, 0, &t) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_file_tensor(reinterpret_cast<nemo_file*>(&t), 0, &t) == NEMO_ERROR_ARGUMENT);
    const char* v = nullptr;
    CHECK(nemo_file_model_value(f, "no such key", &v) == NEMO_ERROR_ARGUMENT);
    CHECK(std::string(nemo_last_error()).find("not one of config, identity") != std::string::npos);
    CHECK(nemo_file_model_value(f, nullptr, &v) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_file_model_value(f, "width", nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(v == nullptr);
    CHECK(nemo_file_metadata(nullptr, "format") == nullptr);
    CHECK(nemo_file_tensor_count(nullptr) == 0);
    nemo_file_free(f);
    nemo_file* g = nullptr;
    CHECK(nemo_file_open((kDemo + "scene.png").c_str(), &g) == NEMO_ERROR_FAILED);
    CHECK(nemo_file_open(nullptr, &g) == NEMO_ERROR_ARGUMENT);
    CHECK(g == nullptr);
    const std::string outputs = std::string(NEMO_BUILD_DIR) + "/test_api_file." + std::to_string(::getpid()) + ".safetensors";
    {
        nemo::weights::SafeTensorsWriter wr;
        wr.add("pts3d", nemo::Tensor::from({1, 2, 2, 3}, std::vector<float>(12, 0.5f)));
        wr.set_metadata("format", "nemo-outputs");
        wr.write(outputs);
    }
    REQUIRE(nemo_file_open(outputs.c_str(), &g) == NEMO_OK);
    CHECK(nemo_file_model_value(g, "width", &v) == NEMO_ERROR_FAILED);
    CHECK(has("not a weights file"));
    const nemo::api::File cf = nemo::api::File::open(outputs);
    CHECK(cf.metadata("format") == "nemo-outputs");
    CHECK(cf.tensor(0).shape[3] == 3);
    nemo_file_free(g);
    std::filesystem::remove(outputs);
}

TEST_CASE("api: the packing cache: on by default, off, or in a given directory", "[api][cache]") {
    namespace fs = std::filesystem;
    const fs::path dir = fs::path(NEMO_BUILD_DIR) / ("test_api_cache." + std::to_string(::getpid()));
    fs::remove_all(dir);
    nemo_load_options o;
    nemo_load_options_init(&o);
    CHECK(o.cache == 1);
    CHECK(o.cache_dir == nullptr);
    const auto files = [&] {
        return fs::exists(dir) ? std::distance(fs::directory_iterator(dir), fs::directory_iterator()) : 0;
    };
    const std::string d = dir.string();
    o.cache_dir = d.c_str();
    o.cache = 0;
    nemo_model* m = nullptr;
    REQUIRE(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_OK);
    nemo_model_free(m);
    CHECK(files() == 0);
    o.cache = 1;
    REQUIRE(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_OK);  // packs into dir
    nemo_model_free(m);
    CHECK(files() == 1);
    REQUIRE(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_OK);  // maps the copy
    nemo_model_info info;
    nemo_model_info_init(&info);
    REQUIRE(nemo_model_get_info(m, &info) == NEMO_OK);
    CHECK(std::string(info.path) == kWeights);
    nemo_model_free(m);
    CHECK(files() == 1);
    // Each precision has its own copy: an int8 load packs a second one (named so), which a
    // later int8 load maps rather than writes again.
    o.precision = NEMO_PRECISION_INT8;
    REQUIRE(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_OK);
    nemo_model_free(m);
    REQUIRE(files() == 2);
    std::vector<fs::path> int8_copies;
    for (const auto& e : fs::directory_iterator(dir))
        if (e.path().string().ends_with(".int8.safetensors")) int8_copies.push_back(e.path());
    REQUIRE(int8_copies.size() == 1);
    const auto written = fs::last_write_time(int8_copies[0]);
    REQUIRE(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_OK);
    REQUIRE(nemo_model_get_info(m, &info) == NEMO_OK);
    CHECK(info.precision == NEMO_PRECISION_INT8);
    nemo_model_free(m);
    CHECK(files() == 2);
    CHECK(fs::last_write_time(int8_copies[0]) == written);
    o.precision = NEMO_PRECISION_DEFAULT;
    o.cache = 2;
    CHECK(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_ERROR_ARGUMENT);
    CHECK(std::string(nemo_last_error()).find("options.cache is 2") != std::string::npos);

    // nemo_model_pack (`nemo pack`): a copy that loads in its precision, which its header
    // names; a packed input refused.
    const std::string packed = (dir / "p.safetensors").string(), again = (dir / "q.safetensors").string();
    for (const auto& [precision, name] : {std::pair{NEMO_PRECISION_INT8, "int8"}, std::pair{NEMO_PRECISION_BF16, "bf16"}}) {
        nemo_load_options_init(&o);
        o.precision = precision;
        REQUIRE(nemo_model_pack(kWeights.c_str(), &o, packed.c_str()) == NEMO_OK);
        REQUIRE(nemo_model_load(packed.c_str(), nullptr, &m) == NEMO_OK);
        REQUIRE(nemo_model_get_info(m, &info) == NEMO_OK);
        CHECK(info.precision == precision);
        nemo_model_free(m);
        CHECK(nemo::api::File::open(packed).model_value("packed_precision") == name);
    }
    CHECK(nemo_model_pack(packed.c_str(), nullptr, again.c_str()) == NEMO_ERROR_FAILED);
    CHECK(std::string(nemo_last_error()).find("pre-packed already") != std::string::npos);
    CHECK_FALSE(fs::exists(again));
    CHECK(nemo_model_pack(kWeights.c_str(), nullptr, nullptr) == NEMO_ERROR_ARGUMENT);
    fs::remove_all(dir);
}

TEST_CASE("api: the precisions by name, as the command line and Python take them", "[api]") {
    using nemo::api::precision_name, nemo::api::precision_named;
    for (const nemo_precision p : {NEMO_PRECISION_F32, NEMO_PRECISION_BF16, NEMO_PRECISION_INT8})
        CHECK(precision_named(precision_name(p)) == p);
    CHECK(precision_name(NEMO_PRECISION_INT8) == "int8");
    CHECK(precision_name(NEMO_PRECISION_DEFAULT) == "default");
    CHECK_FALSE(precision_named("fp16"));
    CHECK_FALSE(precision_named("default"));
    CHECK_FALSE(precision_named("INT8"));
}
