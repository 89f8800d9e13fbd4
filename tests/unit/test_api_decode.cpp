// nemo_decode, the public API's one decode call: its options (force, pairing, a stream,
// timings) against the engine's own decodes, threads that follow the model at each call,
// growable structs read and written by their struct_size, and the log hook.
#include <catch2/catch.hpp>

#include <nemo/nemo.h>
#include <nemo/nemo.hpp>

#include <chrono>
#include <cstddef>
#include <cstring>
#include <filesystem>
#include <string>
#include <unistd.h>
#include <utility>
#include <vector>

namespace {

const std::string kWeights = std::string(NEMO_TESTS_DIR) + "/../weights/default/model.safetensors";

struct Grey {
    std::vector<float> rgb;
    nemo_image image{};
    Grey(int64_t h, int64_t w, float v) : rgb(size_t(h * w * 3), v) { image = {rgb.data(), h, w}; }
};

// Row r of a's pts3d equals row s of b's, bit for bit.
bool same_row(const nemo_outputs* a, int64_t r, const nemo_outputs* b, int64_t s) {
    nemo_array x{}, y{};
    REQUIRE(nemo_outputs_get(a, NEMO_MAP_PTS3D, &x) == NEMO_OK);
    REQUIRE(nemo_outputs_get(b, NEMO_MAP_PTS3D, &y) == NEMO_OK);
    const size_t n = size_t(x.shape[1] * x.shape[2] * 3);
    return r < x.shape[0] && s < y.shape[0] && std::memcmp(x.data + r * n, y.data + s * n, n * sizeof(float)) == 0;
}

int64_t rows(const nemo_outputs* o) {
    int64_t r = 0, s = 0;
    REQUIRE(nemo_outputs_size(o, &r, &s) == NEMO_OK);
    return r;
}

struct Fixture {
    nemo_model* m = nullptr;
    nemo_object *a = nullptr, *b = nullptr;
    Grey t{48, 40, 0.3f}, q0{50, 61, 0.6f}, q1{33, 47, 0.45f};
    Fixture() {
        REQUIRE(nemo_model_load(kWeights.c_str(), nullptr, &m) == NEMO_OK);
        nemo_encode_options eo;
        nemo_encode_options_init(&eo);
        eo.num_points = 40;
        REQUIRE(nemo_model_encode(m, &t.image, 1, &eo, &a) == NEMO_OK);
        eo.num_points = 29;
        eo.seed = 7;
        REQUIRE(nemo_model_encode(m, &t.image, 1, &eo, &b) == NEMO_OK);
    }
    ~Fixture() {
        nemo_object_free(a);
        nemo_object_free(b);
        nemo_model_free(m);
    }
};

}  // namespace

TEST_CASE("api: nemo_decode pairs queries with NeMOs, from a list or a stream", "[api]") {
    Fixture f;
    const nemo_object* objs[2] = {f.a, f.b};
    const nemo_image qs[2] = {f.q0.image, f.q1.image};
    // Defaults (options NULL): every query against every NeMO, row k * 2 + q.
    nemo_outputs* grid = nullptr;
    REQUIRE(nemo_decode(f.m, objs, 2, qs, 2, nullptr, &grid) == NEMO_OK);
    REQUIRE(rows(grid) == 4);
    nemo_outputs* single[2] = {nullptr, nullptr};
    for (int k = 0; k < 2; ++k) {
        REQUIRE(nemo_decode(f.m, &objs[k], 1, qs, 2, nullptr, &single[k]) == NEMO_OK);
        for (int q = 0; q < 2; ++q) CHECK(same_row(grid, k * 2 + q, single[k], q));
    }
    // nemo_of: query i against NeMO nemo_of[i] alone.
    nemo_decode_options o;
    nemo_decode_options_init(&o);
    CHECK(o.struct_size == sizeof o);
    CHECK((o.force == 0 && o.nemo_of == nullptr && o.stream == nullptr && o.timings == nullptr));
    const int64_t crossed[2] = {1, 0};
    o.nemo_of = crossed;
    nemo_outputs* paired = nullptr;
    REQUIRE(nemo_decode(f.m, objs, 2, qs, 2, &o, &paired) == NEMO_OK);
    REQUIRE(rows(paired) == 2);
    CHECK(same_row(paired, 0, single[1], 0));
    CHECK(same_row(paired, 1, single[0], 1));

    // A stream's NeMOs: the same rows, through the same call.
    nemo_stream* st = nullptr;
    REQUIRE(nemo_stream_create(f.m, objs, 2, 0, &st) == NEMO_OK);
    nemo_decode_options so;
    nemo_decode_options_init(&so);
    so.stream = st;
    nemo_outputs *sgrid = nullptr, *spaired = nullptr;
    REQUIRE(nemo_decode(nullptr, nullptr, 0, qs, 2, &so, &sgrid) == NEMO_OK);
    REQUIRE(rows(sgrid) == 4);
    for (int r = 0; r < 4; ++r) CHECK(same_row(sgrid, r, grid, r));
    so.nemo_of = crossed;
    REQUIRE(nemo_decode(f.m, nullptr, 0, qs, 2, &so, &spaired) == NEMO_OK);  // its own model may be named
    for (int r = 0; r < 2; ++r) CHECK(same_row(spaired, r, paired, r));

    SECTION("mistakes are argument errors naming the option") {
        nemo_outputs* none = nullptr;
        const auto fails = [&](const nemo_model* m, const nemo_object* const* ns, size_t n,
                               const nemo_decode_options& opt, const char* says) {
            CHECK(nemo_decode(m, ns, n, qs, 2, &opt, &none) == NEMO_ERROR_ARGUMENT);
            INFO(nemo_last_error());
            CHECK(std::string(nemo_last_error()).find(says) != std::string::npos);
            CHECK(none == nullptr);
        };
        const int64_t past[2] = {0, 2};
        nemo_decode_options bad = o;
        bad.nemo_of = past;
        fails(f.m, objs, 2, bad, "options.nemo_of[1] is 2, there are 2 NeMOs");
        bad = so;
        bad.nemo_of = past;
        fails(nullptr, nullptr, 0, bad, "options.nemo_of[1] is 2");
        bad = so;
        fails(nullptr, objs, 2, bad, "nemos must be NULL");
        bad.force = 1;
        fails(nullptr, nullptr, 0, bad, "force is nemo_stream_create's");
        bad = o;
        bad.force = 3;
        fails(f.m, objs, 2, bad, "options.force is 3");
        bad.force = 0;
        bad.struct_size = 2;
        fails(f.m, objs, 2, bad, "options");
        bad = so;
        nemo_model* other = nullptr;
        REQUIRE(nemo_model_load(kWeights.c_str(), nullptr, &other) == NEMO_OK);
        fails(other, nullptr, 0, bad, "another model");
        nemo_model_free(other);
        bad.stream = reinterpret_cast<const nemo_stream*>(f.a);
        fails(nullptr, nullptr, 0, bad, "options.stream is not a options.stream handle");
        fails(nullptr, objs, 2, o, "model is NULL");
    }
    for (nemo_outputs* x : {grid, single[0], single[1], paired, sgrid, spaired}) nemo_outputs_free(x);
    nemo_stream_free(st);
}

TEST_CASE("api: nemo_decode's timings split the call by stage", "[api]") {
    Fixture f;
    const nemo_object* objs[2] = {f.a, f.b};
    nemo_stream* st = nullptr;
    REQUIRE(nemo_stream_create(f.m, objs, 2, 0, &st) == NEMO_OK);
    nemo_decode_timings tm;
    nemo_decode_timings_init(&tm);
    CHECK(tm.struct_size == sizeof tm);
    nemo_decode_options o;
    nemo_decode_options_init(&o);
    o.stream = st;
    nemo_outputs *plain = nullptr, *timed = nullptr;
    REQUIRE(nemo_decode(nullptr, nullptr, 0, &f.q0.image, 1, &o, &plain) == NEMO_OK);
    o.timings = &tm;
    const auto before = std::chrono::steady_clock::now();
    REQUIRE(nemo_decode(nullptr, nullptr, 0, &f.q0.image, 1, &o, &timed) == NEMO_OK);
    const double call_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - before).count();
    REQUIRE(rows(timed) == 2);
    CHECK((same_row(plain, 0, timed, 0) && same_row(plain, 1, timed, 1)));
    for (double ms : {tm.preprocess_ms, tm.backbone_ms, tm.tokens_ms, tm.head_ms}) CHECK(ms >= 0);
    const double sum = tm.preprocess_ms + tm.backbone_ms + tm.tokens_ms + tm.head_ms;
    INFO("stages " << sum << " ms, the call " << call_ms << " ms");
    CHECK(sum > 0);
    CHECK(sum <= call_ms);
    CHECK(tm.struct_size == sizeof tm);
    CHECK(tm.threads >= 1);

    SECTION("a caller's older, smaller struct gets the fields it has") {
        nemo_decode_timings old;
        nemo_decode_timings_init(&old);
        old.struct_size = offsetof(nemo_decode_timings, backbone_ms);
        old.backbone_ms = old.tokens_ms = old.head_ms = -1;
        o.timings = &old;
        nemo_outputs* x = nullptr;
        REQUIRE(nemo_decode(f.m, objs, 2, &f.q0.image, 1, &o, &x) == NEMO_ERROR_ARGUMENT);  // a list and a stream
        o.stream = nullptr;
        REQUIRE(nemo_decode(f.m, objs, 2, &f.q0.image, 1, &o, &x) == NEMO_OK);  // the list form is timed too
        CHECK(old.struct_size == offsetof(nemo_decode_timings, backbone_ms));
        CHECK(old.preprocess_ms >= 0);
        CHECK((old.backbone_ms == -1 && old.tokens_ms == -1 && old.head_ms == -1));
        nemo_outputs_free(x);
    }
    SECTION("a timings struct without its size") {
        nemo_decode_timings bad{};
        o.timings = &bad;
        nemo_outputs* none = nullptr;
        CHECK(nemo_decode(nullptr, nullptr, 0, &f.q0.image, 1, &o, &none) == NEMO_ERROR_ARGUMENT);
        CHECK(std::string(nemo_last_error()).find("timings") != std::string::npos);
        CHECK(none == nullptr);
    }
    nemo_outputs_free(plain);
    nemo_outputs_free(timed);
    nemo_stream_free(st);
}

TEST_CASE("api: a stream follows its model's thread count at each call", "[api]") {
    Fixture f;
    nemo_stream* st = nullptr;
    REQUIRE(nemo_stream_create(f.m, &f.a, 1, 0, &st) == NEMO_OK);
    nemo_decode_timings tm;
    nemo_decode_timings_init(&tm);
    nemo_decode_options o;
    nemo_decode_options_init(&o);
    o.stream = st;
    o.timings = &tm;
    const auto ran_on = [&](int threads) {
        REQUIRE(nemo_model_set_threads(f.m, threads) == NEMO_OK);
        nemo_outputs* x = nullptr;
        REQUIRE(nemo_decode(nullptr, nullptr, 0, &f.q0.image, 1, &o, &x) == NEMO_OK);
        nemo_outputs_free(x);
        return tm.threads;
    };
    // OpenMP runs any count asked for, also more than the host's cores.
    CHECK(ran_on(1) == 1);
    CHECK(ran_on(3) == 3);
    CHECK(ran_on(1) == 1);
    // The stream keeps the count after its model is freed.
    REQUIRE(nemo_model_set_threads(f.m, 2) == NEMO_OK);
    nemo_model_free(f.m);
    f.m = nullptr;
    nemo_outputs* x = nullptr;
    REQUIRE(nemo_decode(nullptr, nullptr, 0, &f.q0.image, 1, &o, &x) == NEMO_OK);
    CHECK(tm.threads == 2);
    nemo_outputs_free(x);
    nemo_stream_free(st);
}

TEST_CASE("api: the C++ face decodes through the same call", "[api]") {
    using namespace nemo::api;
    const Model model = Model::load(kWeights);
    const Grey t(48, 40, 0.3f), q(50, 61, 0.6f);
    const Nemo n = model.encode({&t.image, 1}, EncodeOptions::random(40));
    const Nemo* ns[2] = {&n, &n};
    const Stream stream(model, ns);
    const Image crops[2] = {q.image, t.image};
    const int64_t of[2] = {1, 0};
    DecodeTimings timings;
    const Outputs o = stream.decode(crops, DecodeOptions().pair(of).time(timings));
    CHECK(o.rows() == 2);
    CHECK(timings.backbone_ms > 0);
    const Outputs direct = model.decode(n, crops);
    for (int r = 0; r < 2; ++r) CHECK(same_row(o.get(), r, direct.get(), r));  // both NeMOs are n
    CHECK(stream.decode(crops).rows() == 4);
    CHECK_THROWS_AS(stream.decode(crops, DecodeOptions::forced()), Error);
}

namespace {
struct Caught {
    std::vector<std::pair<nemo_log_level, std::string>> lines;
};
void catch_line(nemo_log_level level, const char* text, void* user) {
    static_cast<Caught*>(user)->lines.emplace_back(level, text);
}
}  // namespace

TEST_CASE("api: nemo_log_set routes the library's messages", "[api][cache]") {
    namespace fs = std::filesystem;
    const fs::path dir = fs::path(NEMO_BUILD_DIR) / ("test_api_log." + std::to_string(::getpid()));
    fs::remove_all(dir);
    const std::string cache = dir.string();
    nemo_load_options lo;
    nemo_load_options_init(&lo);
    lo.cache_dir = cache.c_str();
    Caught caught;
    nemo_log_set(catch_line, &caught);
    nemo_model* m = nullptr;
    REQUIRE(nemo_model_load(kWeights.c_str(), &lo, &m) == NEMO_OK);  // packs it, once: one info line
    nemo_model_free(m);
    REQUIRE(caught.lines.size() == 1);
    CHECK(caught.lines[0].first == NEMO_LOG_INFO);
    CHECK(caught.lines[0].second.find("packed ") == 0);
    CHECK(caught.lines[0].second.find('\n') == std::string::npos);
    REQUIRE(nemo_model_load(kWeights.c_str(), &lo, &m) == NEMO_OK);  // maps the copy: says nothing
    nemo_model_free(m);
    CHECK(caught.lines.size() == 1);
    // A damaged copy is a warning, and the load goes on.
    for (const auto& e : fs::directory_iterator(dir)) fs::resize_file(e.path(), 100);
    REQUIRE(nemo_model_load(kWeights.c_str(), &lo, &m) == NEMO_OK);
    nemo_model_free(m);
    REQUIRE(caught.lines.size() >= 2);
    CHECK(caught.lines[1].first == NEMO_LOG_WARNING);
    CHECK(caught.lines[1].second.find("cannot use the cached packing") == 0);
    nemo_log_set(nullptr, nullptr);  // stderr again; nothing more reaches the callback
    const size_t seen = caught.lines.size();
    fs::remove_all(dir);
    REQUIRE(nemo_model_load(kWeights.c_str(), &lo, &m) == NEMO_OK);
    nemo_model_free(m);
    CHECK(caught.lines.size() == seen);
    fs::remove_all(dir);
}
