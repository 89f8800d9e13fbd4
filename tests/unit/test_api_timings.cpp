// nemo_stream_decode_timed (the public API's stream timings block): the maps of
// nemo_stream_decode, and each stage's time, within the call's own; the growable struct
// read and written by its struct_size.
#include <catch2/catch.hpp>

#include <nemo/nemo.h>
#include <nemo/nemo.hpp>

#include <chrono>
#include <cstddef>
#include <cstring>
#include <string>
#include <vector>

namespace {

const std::string kWeights = std::string(NEMO_TESTS_DIR) + "/../weights/default/model.safetensors";

struct Grey {
    std::vector<float> rgb;
    nemo_image image{};
    Grey(int64_t h, int64_t w, float v) : rgb(size_t(h * w * 3), v) { image = {rgb.data(), h, w}; }
};

}  // namespace

TEST_CASE("api: stream timings split a frame's decode by stage", "[api]") {
    nemo_model* m = nullptr;
    REQUIRE(nemo_model_load(kWeights.c_str(), nullptr, &m) == NEMO_OK);
    const Grey t(48, 40, 0.3f), q(50, 61, 0.6f);
    nemo_encode_options eo;
    nemo_encode_options_init(&eo);
    eo.num_points = 40;
    nemo_object* obj = nullptr;
    REQUIRE(nemo_model_encode(m, &t.image, 1, &eo, &obj) == NEMO_OK);
    const nemo_object* objs[2] = {obj, obj};
    nemo_stream* st = nullptr;
    REQUIRE(nemo_stream_create(m, objs, 2, 0, &st) == NEMO_OK);

    nemo_outputs *plain = nullptr, *timed = nullptr;
    REQUIRE(nemo_stream_decode(st, &q.image, 1, nullptr, &plain) == NEMO_OK);
    nemo_stream_timings tm;
    nemo_stream_timings_init(&tm);
    CHECK(tm.struct_size == sizeof tm);
    const auto before = std::chrono::steady_clock::now();
    REQUIRE(nemo_stream_decode_timed(st, &q.image, 1, nullptr, &tm, &timed) == NEMO_OK);
    const double call_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - before).count();
    nemo_array x{}, y{};
    REQUIRE(nemo_outputs_get(plain, NEMO_MAP_PTS3D, &x) == NEMO_OK);
    REQUIRE(nemo_outputs_get(timed, NEMO_MAP_PTS3D, &y) == NEMO_OK);
    REQUIRE(x.shape[0] == 2);
    CHECK(std::memcmp(x.data, y.data, size_t(x.shape[0] * x.shape[1] * x.shape[2] * 3) * sizeof(float)) == 0);
    for (double ms : {tm.preprocess_ms, tm.backbone_ms, tm.tokens_ms, tm.head_ms}) CHECK(ms >= 0);
    const double sum = tm.preprocess_ms + tm.backbone_ms + tm.tokens_ms + tm.head_ms;
    INFO("stages " << sum << " ms, the call " << call_ms << " ms");
    CHECK(sum > 0);
    CHECK(sum <= call_ms);
    CHECK(tm.struct_size == sizeof tm);

    SECTION("a caller's older, smaller struct gets the fields it has") {
        nemo_stream_timings old;
        nemo_stream_timings_init(&old);
        old.struct_size = offsetof(nemo_stream_timings, backbone_ms);
        old.backbone_ms = old.tokens_ms = old.head_ms = -1;
        nemo_outputs* o = nullptr;
        REQUIRE(nemo_stream_decode_timed(st, &q.image, 1, nullptr, &old, &o) == NEMO_OK);
        CHECK(old.struct_size == offsetof(nemo_stream_timings, backbone_ms));
        CHECK(old.preprocess_ms >= 0);
        CHECK((old.backbone_ms == -1 && old.tokens_ms == -1 && old.head_ms == -1));
        nemo_outputs_free(o);
    }
    SECTION("no timings, or a struct without its size") {
        nemo_outputs* o = nullptr;
        REQUIRE(nemo_stream_decode_timed(st, &q.image, 1, nullptr, nullptr, &o) == NEMO_OK);
        nemo_outputs_free(o);
        nemo_stream_timings bad{};
        nemo_outputs* none = nullptr;
        CHECK(nemo_stream_decode_timed(st, &q.image, 1, nullptr, &bad, &none) == NEMO_ERROR_ARGUMENT);
        CHECK(std::string(nemo_last_error()).find("timings") != std::string::npos);
        CHECK(none == nullptr);
    }
    SECTION("the C++ face, one crop per NeMO") {
        const nemo::api::Model model = nemo::api::Model::load(kWeights);
        const nemo::api::Nemo n = model.encode({&t.image, 1}, nemo::api::EncodeOptions::random(40));
        const nemo::api::Nemo* ns[2] = {&n, &n};
        const nemo::api::Stream stream(model, ns);
        const nemo::api::Image crops[2] = {q.image, t.image};
        const int64_t of[2] = {1, 0};
        nemo::api::StreamTimings cpp;
        const nemo::api::Outputs o = nemo::api::decode_timed(stream, crops, of, cpp);
        CHECK(o.rows() == 2);
        CHECK(cpp.backbone_ms >= 0);
    }
    nemo_outputs_free(plain);
    nemo_outputs_free(timed);
    nemo_stream_free(st);
    nemo_object_free(obj);
    nemo_model_free(m);
}
