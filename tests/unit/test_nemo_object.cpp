// NeMO object files: round trip, validation errors naming file and tensor, concatenation,
// and the rigid transform + scale (with features_3d_updated recomputed).
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <random>

#include "core/error.hpp"
#include "nets/nemo_object.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"
#include "weights/safetensors.hpp"

using namespace nemo;
using namespace nemo::nets;

namespace {

std::string tmp_path(const std::string& name) {
    const std::string dir = std::string(NEMO_BUILD_DIR) + "/test_nemo_object_tmp";
    std::filesystem::create_directories(dir);
    return dir + "/" + name;
}

Tensor rand_tensor(std::vector<int64_t> shape, std::mt19937& g) {
    Tensor t(shape);
    for (float& v : t.values()) v = std::uniform_real_distribution<float>(-1, 1)(g);
    return t;
}

NemoObject random_object(int64_t n, int64_t d, uint32_t seed) {
    std::mt19937 g(seed);
    NemoObject o;
    o.surface_points = rand_tensor({n, 3}, g);
    o.features_3d = rand_tensor({n, d}, g);
    o.features_3d_updated = rand_tensor({n, d}, g);
    o.sample_points = rand_tensor({n, 3}, g);
    o.distances = rand_tensor({n, 1}, g);
    o.gradients = rand_tensor({n, 3}, g);
    o.model_fingerprint = "fp-abc";
    o.num_templates = 3;
    o.image_size = 224;
    return o;
}

void require_equal(const Tensor& a, const Tensor& b) {
    REQUIRE(a.shape() == b.shape());
    for (int64_t i = 0; i < a.numel(); ++i) REQUIRE(a.data()[i] == b.data()[i]);
}

// Writes the object's tensors with one of them replaced (or dropped when undefined).
void write_with(const NemoObject& o, const std::string& path, const std::string& name,
                const Tensor& replacement, const std::string& format = kNemoObjectFormat) {
    weights::SafeTensorsWriter w;
    const std::pair<const char*, Tensor> all[] = {
        {"surface_points", o.surface_points}, {"features_3d", o.features_3d},
        {"features_3d_updated", o.features_3d_updated}, {"sample_points", o.sample_points},
        {"distances", o.distances}, {"gradients", o.gradients}};
    for (const auto& [n, t] : all) {
        if (n != name) w.add(n, t);
        else if (replacement.defined()) w.add(n, replacement);
    }
    w.set_metadata("format", format);
    w.set_metadata("version", kNemoObjectVersion);
    w.set_metadata("model_fingerprint", o.model_fingerprint);
    w.set_metadata("num_templates", "3");
    w.set_metadata("image_size", "224");
    w.write(path);
}

Encoder golden_encoder() {
    const auto file = weights::SafeTensorsFile::open(std::string(NEMO_TESTS_DIR) +
                                                     "/golden/postnorm_posenc/model.safetensors");
    const auto cfg = weights::ModelConfig::from_json(*file.metadata("config"), file.path());
    weights::Loader loader(file);
    return Encoder::load(loader, cfg);
}

}  // namespace

TEST_CASE("nemo object: save and load round trip", "[nets][nemo_object]") {
    const NemoObject o = random_object(37, 20, 1);
    const std::string path = tmp_path("roundtrip.nemo");
    o.save(path);
    const auto file = weights::SafeTensorsFile::open(path);
    CHECK(*file.metadata("format") == "nemo-object");
    CHECK(*file.metadata("version") == "1");
    const NemoObject r = NemoObject::load(path);
    require_equal(r.surface_points, o.surface_points);
    require_equal(r.features_3d, o.features_3d);
    require_equal(r.features_3d_updated, o.features_3d_updated);
    require_equal(r.sample_points, o.sample_points);
    require_equal(r.distances, o.distances);
    require_equal(r.gradients, o.gradients);
    CHECK(r.model_fingerprint == "fp-abc");
    CHECK(r.num_templates == 3);
    CHECK(r.image_size == 224);
}

TEST_CASE("nemo object: loading names the file and the inconsistent tensor",
          "[nets][nemo_object]") {
    const NemoObject o = random_object(10, 8, 2);
    const std::string path = tmp_path("bad.nemo");
    write_with(o, path, "distances", Tensor({10, 2}));
    CHECK_THROWS_WITH(NemoObject::load(path),
                      Catch::Contains(path) && Catch::Contains("distances") &&
                          Catch::Contains("[10, 2]"));
    write_with(o, path, "features_3d_updated", Tensor({10, 9}));
    CHECK_THROWS_WITH(NemoObject::load(path), Catch::Contains("features_3d_updated"));
    write_with(o, path, "sample_points", Tensor({11, 3}));
    CHECK_THROWS_WITH(NemoObject::load(path), Catch::Contains("sample_points"));
    write_with(o, path, "gradients", Tensor());
    CHECK_THROWS_WITH(NemoObject::load(path),
                      Catch::Contains("gradients") && Catch::Contains("missing"));
    write_with(o, path, "", Tensor(), "nemo-model");
    CHECK_THROWS_WITH(NemoObject::load(path), Catch::Contains("format"));
    Tensor nan_d = o.distances.clone();
    nan_d.data()[3] = std::nanf("");
    write_with(o, path, "distances", nan_d);
    CHECK_THROWS_WITH(NemoObject::load(path), Catch::Contains("non-finite"));
}

TEST_CASE("nemo object: concatenation", "[nets][nemo_object]") {
    const NemoObject a = random_object(5, 6, 3), b = random_object(7, 6, 4);
    const NemoObject c = concatenate(a, b);
    REQUIRE(c.num_points() == 12);
    CHECK(c.num_templates == 6);
    for (int64_t i = 0; i < 7 * 6; ++i)
        REQUIRE(c.features_3d_updated.data()[5 * 6 + i] == b.features_3d_updated.data()[i]);
    for (int64_t i = 0; i < 5 * 3; ++i) REQUIRE(c.surface_points.data()[i] == a.surface_points.data()[i]);
    NemoObject other = b;
    other.model_fingerprint = "fp-other";
    CHECK_THROWS_WITH(concatenate(a, other), Catch::Contains("different weights"));
    CHECK_THROWS_WITH(concatenate(a, random_object(4, 7, 5)), Catch::Contains("widths"));
}

TEST_CASE("nemo object: rigid transform and scale recompute features_3d_updated",
          "[nets][nemo_object]") {
    const Encoder enc = golden_encoder();
    NemoObject o = random_object(9, enc.d, 6);
    o.features_3d_updated = enc.update_features(o.features_3d, o.surface_points);

    // Identity: nothing changes.
    const NemoObject same = transformed(o, Similarity{}, enc);
    require_equal(same.surface_points, o.surface_points);
    for (int64_t i = 0; i < o.features_3d_updated.numel(); ++i)
        REQUIRE(same.features_3d_updated.data()[i] == Approx(o.features_3d_updated.data()[i]));

    // 90 degrees about z, scale 2, shift: (x, y, z) -> 2 (-y, x, z) + t.
    Similarity T;
    T.rotation = {0, -1, 0, 1, 0, 0, 0, 0, 1};
    T.translation = {0.5f, -0.25f, 0.125f};
    T.scale = 2.0f;
    const NemoObject m = transformed(o, T, enc);
    for (int64_t i = 0; i < 9; ++i) {
        const float* p = o.surface_points.data() + 3 * i;
        const float* q = m.surface_points.data() + 3 * i;
        CHECK(q[0] == Approx(-2 * p[1] + 0.5f));
        CHECK(q[1] == Approx(2 * p[0] - 0.25f));
        CHECK(q[2] == Approx(2 * p[2] + 0.125f));
        const float* g = o.gradients.data() + 3 * i;
        const float* h = m.gradients.data() + 3 * i;
        CHECK(h[0] == Approx(-g[1]));
        CHECK(h[1] == Approx(g[0]));
        CHECK(m.distances.data()[i] == Approx(2 * o.distances.data()[i]));
    }
    require_equal(m.features_3d, o.features_3d);
    // features_3d_updated follows the moved points: features_3d + PE(moved surface).
    const Tensor pe = enc.encode_points(m.surface_points);
    double diff = 0;
    for (int64_t i = 0; i < pe.numel(); ++i) {
        REQUIRE(m.features_3d_updated.data()[i] ==
                Approx(o.features_3d.data()[i] + pe.data()[i]).margin(1e-5));
        diff += std::abs(m.features_3d_updated.data()[i] - o.features_3d_updated.data()[i]);
    }
    CHECK(diff > 0);

    Similarity bad;
    bad.rotation = {1, 0, 0, 0, 1, 0, 0, 0, -1};
    CHECK_THROWS_WITH(transformed(o, bad, enc), Catch::Contains("not a rotation"));
}
