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
#include <thread>
#include <unistd.h>
#include <vector>

#include "core/image.hpp"
#include "geometry/detect.hpp"
#include "nets/model.hpp"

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
    CHECK(nemo_model_decode(m, nullptr, 1, &p.image, 1, 0, &maps) == NEMO_ERROR_ARGUMENT);
    const nemo_object* none[1] = {nullptr};
    CHECK(nemo_model_decode(m, none, 1, &p.image, 1, 0, &maps) == NEMO_ERROR_ARGUMENT);
    CHECK(has("nemo is NULL"));
    CHECK(nemo_object_save(obj, nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_outputs_get(nullptr, NEMO_MAP_PTS3D, nullptr) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_stream_decode(nullptr, &p.image, 1, nullptr, &maps) == NEMO_ERROR_ARGUMENT);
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
    REQUIRE(nemo_model_decode(m, &obj, 1, &p.image, 1, 0, &out) == NEMO_OK);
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
    REQUIRE(nemo_model_decode(m, &obj, 1, &im, 1, 0, &out) == NEMO_OK);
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
    REQUIRE(nemo_model_detection_poses(m, obj, &im, det, &k, &pp, 0, poses.data(), &maps) == NEMO_OK);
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
    CHECK(nemo_model_detection_poses(m, obj, &other, det, &k, &pp, 0, poses.data(), nullptr) ==
          NEMO_ERROR_ARGUMENT);
    nemo_outputs_free(maps);
    nemo_detection_free(det);
    nemo_object_free(obj);
    nemo_model_free(m);
}
#endif

TEST_CASE("api: a stream decodes as the model does", "[api]") {
    nemo_model* m = load();
    Picture a(40, 40), b(52, 44);
    nemo_object* objs[2] = {encode(m, a, 24), encode(m, b, 30)};
    nemo_stream* st = nullptr;
    REQUIRE(nemo_stream_create(m, objs, 2, 0, &st) == NEMO_OK);
    nemo_outputs* frame = nullptr;  // one crop against both NeMOs
    REQUIRE(nemo_stream_decode(st, &b.image, 1, nullptr, &frame) == NEMO_OK);
    nemo_outputs* direct = nullptr;
    REQUIRE(nemo_model_decode(m, objs, 2, &b.image, 1, 0, &direct) == NEMO_OK);
    nemo_array x{}, y{};
    REQUIRE(nemo_outputs_get(frame, NEMO_MAP_PTS3D, &x) == NEMO_OK);
    REQUIRE(nemo_outputs_get(direct, NEMO_MAP_PTS3D, &y) == NEMO_OK);
    REQUIRE(x.shape[0] == 2);
    CHECK(std::memcmp(x.data, y.data, size_t(x.shape[0] * x.shape[1] * x.shape[2] * 3) * sizeof(float)) == 0);
    const int64_t bad_of[1] = {2};
    nemo_outputs* none = nullptr;
    CHECK(nemo_stream_decode(st, &b.image, 1, bad_of, &none) == NEMO_ERROR_ARGUMENT);
    CHECK(nemo_stream_decode_with(st, -1, &b.image, 1, &none) == NEMO_ERROR_ARGUMENT);
    nemo_image three[3] = {a.image, b.image, a.image};
    CHECK(nemo_stream_decode(st, three, 3, nullptr, &none) == NEMO_ERROR_ARGUMENT);
    CHECK(none == nullptr);
    nemo_outputs_free(direct);
    nemo_outputs_free(frame);
    nemo_stream_free(st);
    nemo_object_free(objs[0]);
    nemo_object_free(objs[1]);
    nemo_model_free(m);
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
    o.cache = 2;
    CHECK(nemo_model_load(kWeights.c_str(), &o, &m) == NEMO_ERROR_ARGUMENT);
    CHECK(std::string(nemo_last_error()).find("options.cache is 2") != std::string::npos);

    // nemo_model_pack (`nemo pack`): a copy that loads in its precision; a packed input refused.
    const std::string packed = (dir / "p.safetensors").string(), again = (dir / "q.safetensors").string();
    nemo_load_options_init(&o);
    o.precision = NEMO_PRECISION_BF16;
    REQUIRE(nemo_model_pack(kWeights.c_str(), &o, packed.c_str()) == NEMO_OK);
    REQUIRE(nemo_model_load(packed.c_str(), nullptr, &m) == NEMO_OK);
    REQUIRE(nemo_model_get_info(m, &info) == NEMO_OK);
    CHECK(info.precision == NEMO_PRECISION_BF16);
    nemo_model_free(m);
    CHECK(nemo_model_pack(packed.c_str(), nullptr, again.c_str()) == NEMO_ERROR_FAILED);
    CHECK(std::string(nemo_last_error()).find("pre-packed already") != std::string::npos);
    CHECK_FALSE(fs::exists(again));
    CHECK(nemo_model_pack(kWeights.c_str(), nullptr, nullptr) == NEMO_ERROR_ARGUMENT);
    fs::remove_all(dir);
}
