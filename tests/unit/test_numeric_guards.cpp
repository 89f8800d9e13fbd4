// Numeric guards through the public API: NaN/Inf in input images, sample points, weights
// or a NeMO (file or in memory) is a nemo::Error naming what holds it, never a silent NaN
// map; a pose never comes from fewer confident points than required.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "weights/safetensors.hpp"
#if NEMO_WITH_OPENCV
#include "geometry/pose.hpp"
#endif

using nemo::Tensor;

namespace {

const std::string kModel = "postnorm_posenc";
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr float kInf = std::numeric_limits<float>::infinity();

std::string golden_file(const std::string& file) {
    return std::string(NEMO_TESTS_DIR) + "/golden/" + kModel + "/" + file;
}

std::string build_file(const std::string& name) { return std::string(NEMO_BUILD_DIR) + "/" + name; }

const nemo::Model& model() {
    static const nemo::Model m = nemo::Model::load(golden_file("model.safetensors"));
    return m;
}

const nemo::weights::SafeTensorsFile& inputs() {
    static const auto f = nemo::weights::SafeTensorsFile::open(golden_file("inputs.safetensors"));
    return f;
}

std::vector<Tensor> images(const std::string& name) {
    const Tensor batch = inputs().load(name);
    std::vector<Tensor> out;
    for (int64_t i = 0; i < batch.size(0); ++i) out.push_back(batch[i].clone());
    return out;
}

// Runs fn, which must throw a nemo::Error whose message contains every one of `parts`.
template <class Fn>
void require_error(Fn&& fn, const std::vector<std::string>& parts) {
    try {
        fn();
        FAIL("no nemo::Error was thrown");
    } catch (const nemo::Error& e) {
        const std::string msg = e.what();
        INFO("message: " << msg);
        for (const auto& p : parts) CHECK(msg.find(p) != std::string::npos);
    }
}

struct Poison {
    std::string tensor;
    int64_t index;
    float value;
};

// Copy of a safetensors file (F32) with the given elements overwritten.
void write_poisoned(const std::string& src, const std::string& dst,
                    const std::vector<Poison>& poison) {
    const auto file = nemo::weights::SafeTensorsFile::open(src);
    std::vector<Tensor> keep;  // the writer keeps handles; they must live until write()
    nemo::weights::SafeTensorsWriter w;
    for (const auto& name : file.names()) {
        keep.push_back(file.load(name));
        for (const Poison& p : poison)
            if (p.tensor == name) keep.back().data()[p.index] = p.value;
        w.add(name, keep.back());
    }
    for (const auto& [k, v] : file.metadata()) w.set_metadata(k, v);
    w.write(dst);
}

}  // namespace

TEST_CASE("numeric guards: non-finite input images are refused", "[guards]") {
    for (float bad : {kNaN, kInf, -kInf}) {
        INFO("value " << bad);
        auto templates = images("template_images");
        templates[1].data()[7] = bad;
        require_error([&] { model().encode(templates, 32, 0); },
                      {"encode: template image 1", "non-finite", "flat index 7"});

        auto queries = images("query_images");
        queries[0].data()[11] = bad;
        const nemo::NemoObject obj = model().encode(images("template_images"), 32, 0);
        require_error([&] { model().decode(obj, queries); },
                      {"decode: query image 0", "non-finite"});

        // The preprocessed entry points check their tensors too.
        const int64_t S = model().image_size();
        Tensor pre = Tensor({2, S, S, 3});
        pre.data()[pre.numel() - 1] = bad;
        require_error([&] { model().encode_preprocessed(pre, obj.sample_points); },
                      {"encode: templates", "non-finite"});
        require_error([&] { model().decode_preprocessed({&obj, 1}, pre); },
                      {"decode: queries", "non-finite"});
    }
}

TEST_CASE("numeric guards: non-finite sample points are refused", "[guards]") {
    Tensor points = nemo::nets::random_sample_points(40, 3);
    points.data()[3 * 17 + 2] = kNaN;
    require_error([&] { model().encode(images("template_images"), points); },
                  {"encode: sample_points", "non-finite", "flat index 53"});
}

TEST_CASE("numeric guards: a weights tensor holding NaN or Inf fails the load by name",
          "[guards]") {
    // Two tensors of different modules: both are listed in the one error.
    const std::string path = build_file("guards_nan_weights.safetensors");
    write_poisoned(golden_file("model.safetensors"), path,
                   {{"backbone.blocks.0.attn.qkv.weight", 5, kNaN},
                    {"dense_xyz_mapping.regression_head.dpt.act_1_prescale.0.bias", 0, kInf}});
    require_error([&] { nemo::Model::load(path); },
                  {path, "tensor backbone.blocks.0.attn.qkv.weight holds a non-finite value",
                   "flat index 5",
                   "tensor dense_xyz_mapping.regression_head.dpt.act_1_prescale.0.bias holds a non-finite"});
}

TEST_CASE("numeric guards: a NeMO holding NaN or Inf is refused, from a file or in memory",
          "[guards]") {
    const nemo::NemoObject obj = model().encode(images("template_images"), 48, 1);
    const std::string good = build_file("guards_good.nemo");
    obj.save(good);
    for (const char* tensor : {"surface_points", "features_3d_updated", "gradients"}) {
        const std::string bad = build_file(std::string("guards_") + tensor + ".nemo");
        write_poisoned(good, bad, {{tensor, 4, kNaN}});
        require_error([&] { nemo::NemoObject::load(bad); },
                      {bad, std::string("tensor ") + tensor, "non-finite"});
    }
    // One built in memory (never saved) is checked when it is decoded.
    nemo::NemoObject poisoned = obj;
    poisoned.features_3d_updated = obj.features_3d_updated.clone();
    poisoned.features_3d_updated.data()[10] = kInf;
    require_error([&] { model().decode(poisoned, images("query_images")); },
                  {"decode: the NeMO's features_3d_updated", "non-finite", "flat index 10"});
    // The same object unpoisoned decodes to finite maps.
    const nemo::DecodedMaps maps = model().decode(obj, images("query_images"));
    for (float v : maps.pts3d.values()) REQUIRE(std::isfinite(v));
    for (float v : maps.conf.values()) REQUIRE(std::isfinite(v));
}

#if NEMO_WITH_OPENCV
TEST_CASE("numeric guards: a pose from decoded maps needs min_points confident pixels",
          "[guards][geometry]") {
    const nemo::NemoObject obj = model().encode(images("template_images"), 64, 2);
    const nemo::DecodedMaps maps = model().decode(obj, images("query_images"));
    const int64_t S = model().image_size();
    const Tensor pts3d = maps.pts3d[0].clone();
    const nemo::geometry::Box box{0, 0, double(S), double(S)};
    const nemo::geometry::Intrinsics K{100, 100, S / 2.0, S / 2.0};
    nemo::geometry::PoseParams params;
    params.conf_threshold = 0.5;
    params.min_points = 300;

    // Exactly min_points - 1 pixels above the threshold: no pose, with the count.
    Tensor conf = Tensor({S, S});
    for (int i = 0; i < params.min_points - 1; ++i) conf.data()[(i * 7) % (S * S)] = 1;
    int above = 0;
    for (float v : conf.values()) above += v > 0.5f;
    REQUIRE(above == params.min_points - 1);
    auto res = nemo::geometry::estimate_pose(pts3d, conf, box, K, params);
    CHECK_FALSE(res.ok);
    CHECK(res.valid_points == params.min_points - 1);
    CHECK(res.reason == "too few confident points (299 < 300)");
    CHECK(res.T == nemo::geometry::Pose4{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1});

    // A NaN in the decoded points: no pose from the remaining pixels.
    Tensor all_conf = Tensor({S, S});
    for (float& v : all_conf.values()) v = 1;
    Tensor nan_pts = pts3d.clone();
    nan_pts.data()[3 * 5 + 1] = kNaN;
    res = nemo::geometry::estimate_pose(nan_pts, all_conf, box, K, params);
    CHECK_FALSE(res.ok);
    CHECK(res.reason == "non-finite values in the decoded maps (1 pixels in pts3d, 0 in conf)");

    // Fewer than RANSAC's minimal sample is a caller bug.
    params.min_points = 3;
    CHECK_THROWS_AS(nemo::geometry::estimate_pose(pts3d, all_conf, box, K, params), nemo::Error);
}
#endif
