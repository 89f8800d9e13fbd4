// RGB-D tracking on the recorded sequence tests/data/rgbd_sequence (made by
// tests/reference/make_rgbd_sequence.py: colour, 16-bit depth in mm, known poses). Through
// the public API: decoder maps built from the known poses, 10 % too large as a NeMO of the
// wrong size gives (as tests/unit/test_icp.cpp does), posed by nemo_outputs_poses with and
// without depth, cut along nemo_object_pose_box of the previous frame's pose; and through
// `nemo track --depth` with its bad inputs.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nemo/nemo.hpp>
#include <nlohmann/json.hpp>
#include <random>

#include "core/image.hpp"
#include "core/tensor.hpp"
#include "test_util.hpp"
#include "weights/safetensors.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::string kSeq = std::string(NEMO_TESTS_DIR) + "/data/rgbd_sequence";
constexpr double kSize = 1.1;  // the maps' object coordinates are this much too large
constexpr int64_t kS = 64;

struct Sequence {
    nemo_intrinsics K{};
    double wall = 0;
    std::vector<std::array<double, 16>> poses;  // object-to-camera, metres
    std::vector<float> points;                  // object surface points [n, 3], metres
    std::vector<nemo::api::DepthImage> depth;   // metres
    Sequence() {
        std::ifstream in(kSeq + "/poses.json");
        const json j = json::parse(in);
        const auto k = j["intrinsics"];
        K = {k[0], k[1], k[2], k[3]};
        wall = j["wall_m"];
        for (const auto& f : j["frames"]) {
            std::array<double, 16> T;
            for (int i = 0; i < 16; ++i) T[size_t(i)] = f["T_object_to_camera"][i / 4][i % 4];
            poses.push_back(T);
            depth.push_back(nemo::api::load_depth(kSeq + "/depth/" + f["image"].get<std::string>(), 0.001));
        }
        for (const auto& p : j["points"])
            for (int c = 0; c < 3; ++c) points.push_back(p[c]);
    }
    size_t frames() const { return poses.size(); }
    bool object(size_t f, int64_t x, int64_t y) const {
        const auto& d = depth[f];
        if (x < 0 || y < 0 || x >= d.width || y >= d.height) return false;
        const float z = d.values[size_t(y * d.width + x)];
        return z > 0 && z < wall - 0.01;
    }
    // The object's pixels' bounding box on frame f, [x0, x1) x [y0, y1).
    nemo_box object_box(size_t f) const {
        nemo_box b{1e9, 1e9, -1e9, -1e9};
        for (int64_t y = 0; y < depth[f].height; ++y)
            for (int64_t x = 0; x < depth[f].width; ++x)
                if (object(f, x, y)) b = {std::min(b.x0, double(x)), std::min(b.y0, double(y)),
                                          std::max(b.x1, x + 1.0), std::max(b.y1, y + 1.0)};
        return b;
    }
};

const Sequence& sequence() {
    static const Sequence s;
    return s;
}

// A NeMO of the object's points times `scale` (features are not read here).
nemo::api::Nemo points_nemo(double scale) {
    const Sequence& s = sequence();
    const int64_t n = int64_t(s.points.size() / 3);
    std::vector<float> pts(s.points), zeros(size_t(n * 3), 0.f);
    for (float& v : pts) v = float(v * scale);
    nemo_object_arrays a;
    nemo_object_arrays_init(&a);
    a.num_points = n;
    a.width = 1;
    a.data[NEMO_SURFACE_POINTS] = a.data[NEMO_SAMPLE_POINTS] = pts.data();
    a.data[NEMO_FEATURES_3D] = a.data[NEMO_FEATURES_3D_UPDATED] = a.data[NEMO_DISTANCES] = zeros.data();
    a.data[NEMO_GRADIENTS] = zeros.data();
    a.model_identity = "";
    a.num_templates = 1;
    a.image_size = int(kS);
    return nemo::api::Nemo::create(a);
}

// The decoder's maps of frame f's crop `box`: kSize times the object point that the known
// pose and the depth give at each crop pixel (nearest frame pixel) plus 2 mm of noise, 10 %
// of them random points; conf and masks 1 there.
std::string write_maps(size_t f, const nemo_box& box, const fs::path& dir) {
    const Sequence& s = sequence();
    std::mt19937 rng(uint32_t(11 + f));
    std::normal_distribution<double> noise(0, 0.002);
    std::uniform_real_distribution<double> U(0, 1);
    const double* T = s.poses[f].data();
    nemo::Tensor pts({1, kS, kS, 3}), conf({1, kS, kS});
    const double step = (box.x1 - box.x0) / double(kS);
    for (int64_t v = 0; v < kS; ++v)
        for (int64_t u = 0; u < kS; ++u) {
            const double x = box.x0 + double(u) * step, y = box.y0 + double(v) * step;
            const int64_t px = std::lround(x), py = std::lround(y);
            if (!s.object(f, px, py)) continue;
            const double z = s.depth[f].values[size_t(py * s.depth[f].width + px)];
            const double P[3] = {z * (x - s.K.cx) / s.K.fx - T[3], z * (y - s.K.cy) / s.K.fy - T[7], z - T[11]};
            const int64_t i = v * kS + u;
            const bool wild = U(rng) < 0.1;
            for (int c = 0; c < 3; ++c)  // R^T (P - t)
                pts.data()[3 * i + c] = float(wild ? kSize * (0.1 * U(rng) - 0.05)
                                                   : kSize * (T[c] * P[0] + T[4 + c] * P[1] + T[8 + c] * P[2]) +
                                                         noise(rng));
            conf.data()[i] = 1;
        }
    nemo::weights::SafeTensorsWriter w;
    w.add("pts3d", pts);
    for (const char* name : {"conf", "depth_scaled", "depth_scaled_conf", "mask", "mask_full"}) w.add(name, conf);
    w.set_metadata("format", "nemo-outputs");
    const std::string path = (dir / ("outputs" + std::to_string(f) + ".safetensors")).string();
    w.write(path);
    return path;
}

// Translation (metres) and rotation (degrees) error of T against frame f's pose.
std::pair<double, double> pose_error(size_t f, const double* T) {
    const auto& G = sequence().poses[f];
    double dt = 0, tr = 0;
    for (int i = 0; i < 3; ++i) {
        dt += (T[i * 4 + 3] - G[size_t(i * 4 + 3)]) * (T[i * 4 + 3] - G[size_t(i * 4 + 3)]);
        for (int k = 0; k < 3; ++k) tr += T[i * 4 + k] * G[size_t(i * 4 + k)];
    }
    return {std::sqrt(dt), std::acos(std::clamp((tr - 1) / 2, -1.0, 1.0)) * 180 / M_PI};
}

nemo::api::Pose true_pose(size_t f) {
    nemo::api::Pose p;
    p.ok = 1;
    std::copy(sequence().poses[f].begin(), sequence().poses[f].end(), p.T);
    return p;
}

// ADD: the mean distance (metres) of the object's points under T and under frame f's pose.
double add_error(size_t f, const double* T) {
    const Sequence& s = sequence();
    const auto& G = s.poses[f];
    double sum = 0;
    for (size_t i = 0; i < s.points.size(); i += 3) {
        double d2 = 0;
        for (int r = 0; r < 3; ++r) {
            double d = T[r * 4 + 3] - G[size_t(r * 4 + 3)];
            for (int c = 0; c < 3; ++c) d += (T[r * 4 + c] - G[size_t(r * 4 + c)]) * s.points[i + size_t(c)];
            d2 += d * d;
        }
        sum += std::sqrt(d2);
    }
    return sum / double(s.points.size() / 3);
}

bool inside(const nemo_box& inner, const nemo_box& outer) {
    return inner.x0 >= outer.x0 && inner.y0 >= outer.y0 && inner.x1 <= outer.x1 && inner.y1 <= outer.y1;
}

fs::path scratch(const std::string& name) {
    const fs::path d = fs::path(NEMO_BUILD_DIR) / (name + "." + std::to_string(::getpid()));
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

}  // namespace

TEST_CASE("track: ICP lowers the pose error on every frame of the recorded RGB-D sequence", "[track][icp]") {
    const Sequence& s = sequence();
    REQUIRE(s.frames() == 6);
    const fs::path dir = scratch("test_track_rgbd");
    const nemo::api::Nemo obj = points_nemo(kSize);
    const nemo::api::Nemo* nemos[] = {&obj};
    nemo::api::PoseParams pp;
    pp.conf_threshold = 0.5;
    nemo::api::PoseBoxParams bp;
    bp.nemo_scale = 1 / kSize;  // the NeMO is kSize too large
    // The crop's pointmap as ICP's source, as nemo pose --outputs --depth has it. (The NeMO
    // source diverged here on some frames, scale 5 on frame 1 with 1,500 points: see the
    // closing note of issue 40.)
    nemo::api::IcpParams ip;
    ip.source = NEMO_ICP_SOURCE_POINTMAP;
    for (size_t f = 0; f < s.frames(); ++f) {
        // The crop a tracker cuts: around the points at the last frame's pose (this frame's
        // on the first).
        const nemo::api::PredictedBox pb =
            nemo::api::pose_box(obj, true_pose(f ? f - 1 : 0), s.K, s.depth[f].height, s.depth[f].width, bp);
        REQUIRE(pb.found);
        const nemo::api::Outputs maps = nemo::api::Outputs::load(write_maps(f, pb.box, dir));
        const nemo_depth depth = s.depth[f].depth();
        nemo::api::PosesTimings t;
        const nemo::api::FramePoses with =
            nemo::api::frame_poses(maps, {&pb.box, 1}, nemos, {}, s.K, &depth, pp, ip, &t);
        const nemo::api::FramePoses without = nemo::api::frame_poses(maps, {&pb.box, 1}, nemos, {}, s.K, nullptr, pp);
        REQUIRE(with.pnp[0].ok);
        const int64_t nowhere[] = {1};  // one NeMO given
        CHECK_THROWS_WITH(nemo::api::frame_poses(maps, {&pb.box, 1}, nemos, nowhere, s.K, &depth, pp, ip),
                          Catch::Contains("nemo_of[0] = 1 names no NeMO"));
        REQUIRE(without.icp.empty());
        CHECK(std::equal(with.pnp[0].T, with.pnp[0].T + 16, without.pnp[0].T));  // ICP leaves PnP alone
        const auto [t0, r0] = pose_error(f, with.pnp[0].T);
        const nemo::api::IcpResult& icp = with.icp[0];
        INFO("frame " << f << ": " << icp.reason);
        REQUIRE(icp.ok);
        const auto [t1, r1] = pose_error(f, icp.T);
        const double add0 = add_error(f, with.pnp[0].T), add1 = add_error(f, icp.T);
        INFO("PnP " << t0 * 1e3 << " mm " << r0 << " deg ADD " << add0 * 1e3 << " mm -> ICP " << t1 * 1e3 << " mm "
                    << r1 << " deg ADD " << add1 * 1e3 << " mm, scale " << icp.scale << ", " << icp.iterations
                    << " iterations, " << t.icp_ms << " ms");
        CHECK(add0 > 0.02);      // PnP on maps 10 % too large: about 10 % of 0.4 m too far
        CHECK(add1 < add0 / 4);  // measured: ADD 38-44 mm -> 2.3-3.6 mm
        CHECK(add1 < 0.005);
        CHECK(t1 < t0);
        // ICP fits distance and scale; the rotation it may give back is bounded (measured: up
        // to 3.0 degrees above PnP's, 4.6 degrees in all, with 2 mm of pointmap noise).
        CHECK(r1 < r0 + 4.5);
        // 2 mm of noise on a 5 cm object shrinks the fitted scale (geometry/icp.hpp): 0.862-0.882.
        CHECK(icp.scale == Approx(1 / kSize).epsilon(0.07));
        CHECK(icp.iterations <= nemo::api::IcpParams().max_iterations);
        CHECK(t.icp_ms > 0);
    }
    fs::remove_all(dir);
}

TEST_CASE("track: the crop from the last pose contains the object on every frame after the first", "[track]") {
    const Sequence& s = sequence();
    const nemo::api::Nemo obj = points_nemo(1.0);
    const int64_t H = s.depth[0].height, W = s.depth[0].width;
    for (size_t f = 1; f < s.frames(); ++f) {
        const nemo::api::PredictedBox b = nemo::api::pose_box(obj, true_pose(f - 1), s.K, H, W);
        REQUIRE(b.found);
        const nemo_box o = s.object_box(f);
        INFO("frame " << f << ": object [" << o.x0 << ", " << o.y0 << ", " << o.x1 << ", " << o.y1 << "], crop ["
                      << b.box.x0 << ", " << b.box.y0 << ", " << b.box.x1 << ", " << b.box.y1 << "]");
        CHECK(inside(o, b.box));
        CHECK(b.box.x1 - b.box.x0 == Approx(b.box.y1 - b.box.y0));
        CHECK(b.box.x1 - b.box.x0 < 2.0 * std::max(o.x1 - o.x0, o.y1 - o.y0));  // a crop, not the frame
    }
    // No pose, a pose behind the camera, one that looks elsewhere: no box, a reason.
    nemo::api::Pose none;
    CHECK_THAT(nemo::api::pose_box(obj, none, s.K, H, W).reason, Catch::Equals("no pose"));
    nemo::api::Pose behind = true_pose(0);
    behind.T[11] = -0.4;
    CHECK_THAT(nemo::api::pose_box(obj, behind, s.K, H, W).reason, Catch::Contains("behind the camera"));
    nemo::api::Pose aside = true_pose(0);
    aside.T[3] = 5;
    const nemo::api::PredictedBox b = nemo::api::pose_box(obj, aside, s.K, H, W);
    CHECK_FALSE(b.found);
    CHECK_THAT(b.reason, Catch::Contains("outside the image"));
    nemo::api::PoseBoxParams bad;
    bad.margin = -1;
    CHECK_THROWS_WITH(nemo::api::pose_box(obj, true_pose(0), s.K, H, W, bad), Catch::Contains("margin >= 0"));
}

#ifdef NEMO_CLI
TEST_CASE("track: nemo track --depth on the recorded sequence, and depth that does not fit", "[track][cli]") {
    const fs::path d = scratch("test_track_rgbd_cli");
    const std::string seq = kSeq + "/rgb";
    auto r = test_util::run_nemo("encode --quiet --threads 2 --num-points 100 --out " + (d / "o.nemo").string() + " " +
                                     seq + "/000000.png",
                                 d.string());
    REQUIRE(r.status == 0);
    const std::string base = "track --quiet --threads 2 --video " + seq + " --nemo " + (d / "o.nemo").string() +
                             " --intrinsics 150,150,64,48 --conf-threshold 0 --min-inlier-ratio 0 --min-points 6";
    const auto lines = [](const fs::path& p) {
        std::vector<json> v;
        std::ifstream in(p);
        for (std::string l; std::getline(in, l);) v.push_back(json::parse(l));
        return v;
    };
    r = test_util::run_nemo(base + " --depth " + kSeq + "/depth --out " + (d / "t.jsonl").string(), d.string());
    INFO(r.err);
    REQUIRE(r.status == 0);
    const std::vector<json> ok = lines(d / "t.jsonl");
    REQUIRE(ok.size() == 6);
    for (const json& l : ok) {
        CHECK(l["stages_ms"]["icp"].get<double>() >= 0);
        const json& o = l["objects"][0];
        CHECK(o["icp"]["ok"].is_boolean());
        CHECK((o["icp"]["ok"] || !o["icp"]["reason"].get<std::string>().empty()));
        CHECK(o["pose"].contains("T"));
        const std::string crop = o["crop"];
        CHECK((crop == "pose" || crop == "box"));
    }

    // Depth that does not fit: named with its colour frame, or (--depth-optional) no ICP.
    const auto depth_dir = [&](const std::string& name, int frames) {
        const fs::path p = d / name;
        fs::create_directories(p);
        for (int f = 0; f < frames; ++f) {
            const std::string file = "00000" + std::to_string(f) + ".png";
            fs::copy_file(kSeq + "/depth/" + file, p / file);
        }
        return p;
    };
    const fs::path small = depth_dir("small", 6);
    fs::remove(small / "000002.png");
    test_util::write_png16((small / "000002.png").string(), 64, 48, std::vector<uint16_t>(64 * 48, 400));
    r = test_util::run_nemo(base + " --depth " + small.string() + " --out " + (d / "s.jsonl").string(), d.string());
    CHECK(r.status != 0);
    CHECK_THAT(r.err, Catch::Contains("small/000002.png is 64 x 48") && Catch::Contains("rgb/000002.png 128 x 96"));
    r = test_util::run_nemo(base + " --depth " + small.string() + " --depth-optional --max-frames 3 --out " +
                                (d / "so.jsonl").string(),
                            d.string());
    REQUIRE(r.status == 0);
    const std::vector<json> so = lines(d / "so.jsonl");
    REQUIRE(so.size() == 3);
    CHECK_FALSE(so[2]["objects"][0]["icp"]["ok"].get<bool>());
    CHECK_THAT(so[2]["objects"][0]["icp"]["reason"].get<std::string>(), Catch::Contains("64 x 48"));

    for (int channels : {1, 3}) {  // 8-bit grey, 8-bit colour
        const fs::path p = depth_dir("eight" + std::to_string(channels), 6);
        fs::remove(p / "000001.png");
        const std::vector<uint8_t> px(size_t(128 * 96 * channels), 100);
        nemo::write_png((p / "000001.png").string(), 128, 96, channels, px.data());
        r = test_util::run_nemo(base + " --depth " + p.string() + " --out " + (d / "e.jsonl").string(), d.string());
        CHECK(r.status != 0);
        CHECK_THAT(r.err, Catch::Contains("expected a 16-bit single-channel PNG") &&
                              Catch::Contains("the depth frame of " + seq + "/000001.png"));
    }

    const fs::path zero = d / "zero";
    fs::create_directories(zero);
    for (int f = 0; f < 6; ++f)
        test_util::write_png16((zero / ("00000" + std::to_string(f) + ".png")).string(), 128, 96,
                               std::vector<uint16_t>(128 * 96, 0));
    r = test_util::run_nemo(base + " --depth " + zero.string() + " --max-frames 2 --out " + (d / "z.jsonl").string(),
                            d.string());
    INFO(r.err);
    REQUIRE(r.status == 0);
    for (const json& l : lines(d / "z.jsonl")) {
        CHECK_FALSE(l["objects"][0]["icp"]["ok"].get<bool>());
        CHECK_FALSE(l["objects"][0]["icp"]["reason"].get<std::string>().empty());
    }

    // Depth shorter than colour: refused before any frame is processed.
    const fs::path shorter = depth_dir("shorter", 3);
    r = test_util::run_nemo(base + " --depth " + shorter.string() + " --out " + (d / "short.jsonl").string(),
                            d.string());
    CHECK(r.status != 0);
    CHECK_THAT(r.err, Catch::Contains("no depth frame " + (shorter / "000003.png").string() + " for " + seq +
                                      "/000003.png"));
    CHECK_FALSE(fs::exists(d / "short.jsonl"));
    r = test_util::run_nemo(base + " --depth-optional --out " + (d / "x.jsonl").string(), d.string());
    CHECK_THAT(r.err, Catch::Contains("--depth-optional needs --depth"));
    fs::remove_all(d);
}
#endif
