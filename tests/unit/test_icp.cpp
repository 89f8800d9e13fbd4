// ICP with depth: a synthetic object (three overlapping spheres: curved, not symmetric, so
// scale and pose are both observable) in front of a wall, rendered into a depth image and
// into decoder maps whose object coordinates are 10 % too large, as a NeMO of the wrong
// size gives: PnP alone is then 10 % too far. ICP must recover the true pose and scale,
// through the library and through `nemo pose --outputs ... --depth ... --icp-source pointmap`.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>

#include "core/error.hpp"
#include "geometry/detect.hpp"
#include "geometry/icp.hpp"
#include "test_util.hpp"
#include "weights/safetensors.hpp"

using namespace nemo;
using namespace nemo::geometry;
namespace fs = std::filesystem;

namespace {

constexpr double kSize = 1.1;  // the maps' object coordinates are this much too large
constexpr int kW = 320, kH = 240, kS = 64;
constexpr double kWall = 0.9;  // metres: background behind the object

struct Sphere {
    double c[3], r;
};
const Sphere kSpheres[] = {{{0, 0, 0}, 0.05}, {{0.045, 0.02, 0.01}, 0.035}, {{-0.03, 0.04, -0.02}, 0.03}};

struct Scene {
    Intrinsics K{500, 500, 160, 120};
    double R[9], t[3] = {0.015, -0.01, 0.6};
    Scene() {
        // object-to-camera rotation: 40 degrees about a tilted axis
        const double ax[3] = {0.3, 0.8, 0.52}, n = std::sqrt(0.09 + 0.64 + 0.2704), a = 0.7;
        const double x = ax[0] / n, y = ax[1] / n, z = ax[2] / n, c = std::cos(a), s = std::sin(a);
        const double M[9] = {c + x * x * (1 - c),     x * y * (1 - c) - z * s, x * z * (1 - c) + y * s,
                             y * x * (1 - c) + z * s, c + y * y * (1 - c),     y * z * (1 - c) - x * s,
                             z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)};
        std::copy(M, M + 9, R);
    }
    // Ray through image point (x, y): depth z of the first hit and the object point there.
    bool cast(double x, double y, double& z, double X[3]) const {
        const double d[3] = {(x - K.cx) / K.fx, (y - K.cy) / K.fy, 1};
        double best = 1e300;
        for (const Sphere& sp : kSpheres) {
            double c[3];
            for (int i = 0; i < 3; ++i)
                c[i] = R[i * 3] * sp.c[0] + R[i * 3 + 1] * sp.c[1] + R[i * 3 + 2] * sp.c[2] + t[i];
            const double a = d[0] * d[0] + d[1] * d[1] + 1, b = d[0] * c[0] + d[1] * c[1] + d[2] * c[2];
            const double q = b * b - a * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2] - sp.r * sp.r);
            if (q < 0) continue;
            const double s = (b - std::sqrt(q)) / a;
            if (s > 0 && s < best) best = s;
        }
        if (best > 1e299) return false;
        z = best;
        const double P[3] = {best * d[0] - t[0], best * d[1] - t[1], best - t[2]};
        for (int i = 0; i < 3; ++i) X[i] = R[i] * P[0] + R[3 + i] * P[1] + R[6 + i] * P[2];  // R^T
        return true;
    }
    Pose4 pose(double tscale) const {
        return {R[0], R[1], R[2], tscale * t[0], R[3], R[4], R[5], tscale * t[1],
                R[6], R[7], R[8], tscale * t[2], 0,    0,    0,    1};
    }
};

// Depth in metres: the object, else the wall; noise 1 mm, 3 % holes, 3 % wild outliers.
Tensor render_depth(const Scene& sc, Tensor* mask) {
    std::mt19937 rng(7);
    std::normal_distribution<double> noise(0, 0.001);
    std::uniform_real_distribution<double> U(0, 1);
    Tensor d = Tensor::empty({kH, kW});
    if (mask) *mask = Tensor::empty({kH, kW});
    for (int y = 0; y < kH; ++y)
        for (int x = 0; x < kW; ++x) {
            double z = kWall, X[3];
            const bool hit = sc.cast(x, y, z, X);
            if (mask) mask->data()[y * kW + x] = hit ? 1.f : 0.f;
            const double u = U(rng);
            z = u < 0.03 ? 0 : u < 0.06 ? 0.3 + 0.7 * U(rng) : z + noise(rng);
            d.data()[y * kW + x] = float(z);
        }
    return d;
}

Box object_box(const Scene& sc) {
    Box b{1e9, 1e9, -1e9, -1e9};
    for (int y = 0; y < kH; ++y)
        for (int x = 0; x < kW; ++x) {
            double z, X[3];
            if (!sc.cast(x, y, z, X)) continue;
            b.x0 = std::min(b.x0, double(x)), b.y0 = std::min(b.y0, double(y));
            b.x1 = std::max(b.x1, x + 1.0), b.y1 = std::max(b.y1, y + 1.0);
        }
    return square_box_around(b, kW, kH);
}

// Decoder maps of the crop: pts3d = kSize * object point + 2 mm noise, 10 % of the
// object's pixels replaced by random points; conf 1 / mask 1 on the object.
DecodedMaps render_maps(const Scene& sc, const Box& box) {
    std::mt19937 rng(11);
    std::normal_distribution<double> noise(0, 0.002);
    std::uniform_real_distribution<double> U(0, 1);
    DecodedMaps m{Tensor({kS, kS, 3}), Tensor({kS, kS}), Tensor({kS, kS}), Tensor({kS, kS})};
    const double s = kS / box.width();
    for (int v = 0; v < kS; ++v)
        for (int u = 0; u < kS; ++u) {
            double z, X[3];
            // crop pixel (u, v) is image point (u / s + x0, v / s + y0) (pose.hpp)
            if (!sc.cast(u / s + box.x0, v / s + box.y0, z, X)) continue;
            const int i = v * kS + u;
            const bool wild = U(rng) < 0.1;
            for (int c = 0; c < 3; ++c)
                m.pts3d.data()[3 * i + c] = float(wild ? kSize * (0.2 * U(rng) - 0.1) : kSize * X[c] + noise(rng));
            m.conf.data()[i] = m.mask.data()[i] = m.mask_full.data()[i] = 1;
        }
    return m;
}

// Translation error (metres) and rotation error (degrees) of T against the scene's pose.
std::pair<double, double> pose_error(const Scene& sc, const Pose4& T) {
    double dt = 0, tr = 0;
    for (int i = 0; i < 3; ++i) {
        dt += (T[i * 4 + 3] - sc.t[i]) * (T[i * 4 + 3] - sc.t[i]);
        for (int k = 0; k < 3; ++k) tr += T[i * 4 + k] * sc.R[i * 3 + k];  // trace(T_R R^T)
    }
    return {std::sqrt(dt), std::acos(std::clamp((tr - 1) / 2, -1.0, 1.0)) * 180 / M_PI};
}

// Points all over the three spheres' union surface (front and back), kSize too large.
Tensor nemo_points() {
    std::mt19937 rng(3);
    std::normal_distribution<double> g(0, 1);
    std::vector<float> v;
    while (v.size() < 3 * 1500) {
        const Sphere& sp = kSpheres[v.size() / 3 % 3];
        double d[3] = {g(rng), g(rng), g(rng)};
        const double n = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        double p[3];
        for (int i = 0; i < 3; ++i) p[i] = sp.c[i] + sp.r * d[i] / n;
        bool inside = false;  // inside another sphere: not on the union's surface
        for (const Sphere& o : kSpheres) {
            const double e = std::hypot(p[0] - o.c[0], p[1] - o.c[1], p[2] - o.c[2]);
            inside |= &o != &sp && e < o.r;
        }
        if (!inside)
            for (double x : p) v.push_back(float(kSize * x));
    }
    return Tensor::from({int64_t(v.size() / 3), 3}, v);
}

}  // namespace

TEST_CASE("icp: similarity ICP recovers pose and scale from PnP on 10 % too large maps", "[geometry][icp]") {
    const Scene sc;
    Tensor mask;
    const Tensor depth = render_depth(sc, &mask);
    const Box box = object_box(sc);
    const DecodedMaps maps = render_maps(sc, box);
    PoseParams pp;
    pp.conf_threshold = 0.5;
    const PoseResult pnp = estimate_pose(maps.pts3d, maps.conf, box, sc.K, pp);
    REQUIRE(pnp.ok);
    const auto [t0, r0] = pose_error(sc, pnp.T);
    CHECK(t0 > 0.05);  // about 10 % of 0.6 m
    for (IcpSource src : {IcpSource::pointmap, IcpSource::nemo}) {
        const IcpResult icp = refine_crop_pose(pnp, maps, box, sc.K, depth, src, nemo_points(), pp);
        INFO("source " << (src == IcpSource::nemo ? "nemo" : "pointmap") << ": " << icp.reason);
        REQUIRE(icp.ok);
        const auto [t1, r1] = pose_error(sc, icp.T);
        INFO("PnP " << t0 * 1000 << " mm " << r0 << " deg -> ICP " << t1 * 1000 << " mm " << r1
                    << " deg, scale " << icp.scale << ", rmse " << icp.inlier_rmse * 1000 << " mm, "
                    << icp.iterations << " iterations");
        CHECK(t1 < 0.002);
        CHECK(r1 < 1.5);
        CHECK(icp.scale == Approx(1 / kSize).epsilon(0.01));
        CHECK(icp.inlier_rmse < 0.002);
        CHECK(icp.inliers > icp.correspondences / 2);
    }
}

TEST_CASE("icp: rigid ICP refines a perturbed pose of correctly sized points", "[geometry][icp]") {
    const Scene sc;
    Tensor mask;
    const Tensor depth = render_depth(sc, &mask);
    Tensor pts = nemo_points();
    for (float& v : pts.values()) v = float(v / kSize);
    Pose4 start = sc.pose(1.0);
    start[3] += 0.01, start[11] += 0.02;  // 1 cm sideways, 2 cm deeper
    IcpParams ip;
    ip.estimate_scale = false;
    const IcpResult icp = refine_pose_icp(pts, true, start, depth, mask, sc.K, ip);
    INFO(icp.reason);
    REQUIRE(icp.ok);
    CHECK(icp.scale == 1.0);
    CHECK(pose_error(sc, icp.T).first < 0.002);
    CHECK(pose_error(sc, icp.T).second < 1.5);
}

TEST_CASE("icp: missing, empty and inconsistent depth give a reason, not a pose", "[geometry][icp]") {
    const Scene sc;
    Tensor mask;
    const Tensor depth = render_depth(sc, &mask);
    const Tensor pts = nemo_points();
    Tensor zero = depth.clone();
    for (float& v : zero.values()) v = 0;
    IcpResult r = refine_pose_icp(pts, true, sc.pose(kSize), zero, mask, sc.K);
    CHECK_FALSE(r.ok);
    CHECK(r.reason == "no depth inside the predicted mask");
    CHECK(r.T == sc.pose(kSize));  // the pose it was given
    // The "object" seen is a wall 2 m away: no scale within 1.5x fits.
    Tensor wall = depth.clone();
    for (float& v : wall.values()) v = 2.0f;
    r = refine_pose_icp(pts, true, sc.pose(kSize), wall, mask, sc.K);
    CHECK_FALSE(r.ok);
    CHECK_THAT(r.reason, Catch::StartsWith("inconsistent with the depth"));
    // Mask and depth of different sizes are a caller bug.
    CHECK_THROWS_WITH(refine_pose_icp(pts, true, sc.pose(1), depth, Tensor({2, 2}), sc.K),
                      Catch::Contains("same [H, W]"));
}

#ifdef NEMO_CLI
TEST_CASE("icp: nemo pose --outputs --depth --icp-source pointmap", "[cli][icp]") {
    const fs::path dir = fs::path(NEMO_BUILD_DIR) / ("test_icp_cli." + std::to_string(::getpid()));
    fs::create_directories(dir);
    const Scene sc;
    const Tensor depth = render_depth(sc, nullptr);
    std::vector<uint16_t> raw(size_t(kW) * kH);
    for (size_t i = 0; i < raw.size(); ++i) raw[i] = uint16_t(std::lround(depth.data()[i] / 1e-4));
    test_util::write_png16((dir / "depth.png").string(), kW, kH, raw);
    const Box box = object_box(sc);
    const DecodedMaps m = render_maps(sc, box);
    weights::SafeTensorsWriter w;
    const Tensor pts = m.pts3d.reshape(std::vector<int64_t>{1, kS, kS, 3}),
                 conf = m.conf.reshape(std::vector<int64_t>{1, kS, kS}),
                 mask = m.mask.reshape(std::vector<int64_t>{1, kS, kS});
    w.add("pts3d", pts);
    w.add("conf", conf);
    w.add("depth_scaled", conf);
    w.add("depth_scaled_conf", conf);
    w.add("mask", mask);
    w.add("mask_full", mask);
    w.set_metadata("format", "nemo-outputs");
    w.write((dir / "outputs.safetensors").string());
    char base[512];
    std::snprintf(base, sizeof base, "pose --quiet --outputs %s --intrinsics 500,500,160,120 --box %g,%g,%g,%g "
                  "--conf-threshold 0.5",
                  (dir / "outputs.safetensors").c_str(), box.x0, box.y0, box.x1, box.y1);
    const std::string json = (dir / "pose.json").string();
    const std::string dep = " --depth " + (dir / "depth.png").string() + " --depth-scale 0.0001";
    auto r = test_util::run_nemo(std::string(base) + dep + " --icp-source pointmap --json " + json, dir.string());
    INFO(r.err);
    REQUIRE(r.status == 0);
    std::ifstream in(json);
    const auto j = nlohmann::json::parse(in);
    const auto& p = j["poses"][0];
    REQUIRE(p["ok"] == true);
    REQUIRE(p["icp"]["ok"] == true);
    Pose4 before, after;
    for (int i = 0; i < 16; ++i) {
        before[size_t(i)] = p["icp"]["T_before"][i / 4][i % 4];
        after[size_t(i)] = p["T"][i / 4][i % 4];
    }
    const auto [t0, r0] = pose_error(sc, before);
    const auto [t1, r1] = pose_error(sc, after);
    WARN("nemo pose ICP: PnP " << t0 * 1000 << " mm / " << r0 << " deg -> " << t1 * 1000 << " mm / "
                               << r1 << " deg; scale " << double(p["icp"]["scale"]) << ", inlier RMSE "
                               << double(p["icp"]["inlier_rmse"]) * 1000 << " mm, "
                               << int(p["icp"]["iterations"]) << " iterations");
    CHECK(t0 > 0.05);
    CHECK(t1 < 0.002);
    CHECK(r1 < 1.5);
    CHECK(double(p["icp"]["scale"]) == Approx(1 / kSize).epsilon(0.01));
    CHECK(double(p["icp"]["inlier_rmse"]) < 0.002);
    CHECK(int(p["icp"]["iterations"]) >= 1);

    // User errors: one line, non-zero exit, no JSON.
    fs::remove(json);
    const auto one_line = [](const std::string& e) { return std::count(e.begin(), e.end(), '\n') == 1; };
    r = test_util::run_nemo(std::string(base) + dep + " --icp-source nemo --json " + json, dir.string());
    CHECK(r.status != 0);
    CHECK(one_line(r.err));
    CHECK_THAT(r.err, Catch::Contains("--icp-source pointmap"));
    r = test_util::run_nemo(std::string(base) + " --depth " + NEMO_TESTS_DIR +
                                "/../weights/default/demo/scene.png --json " + json,
                            dir.string());
    CHECK(r.status != 0);
    CHECK(one_line(r.err));
    CHECK_THAT(r.err, Catch::Contains("16-bit single-channel"));
    r = test_util::run_nemo(std::string(base) + " --depth-scale 0.001 --json " + json, dir.string());
    CHECK(r.status != 0);
    CHECK_THAT(r.err, Catch::Contains("need --depth"));
    r = test_util::run_nemo(std::string(base) + " --depth " + (dir / "nope.png").string() + " --json " + json,
                            dir.string());
    CHECK(r.status != 0);
    CHECK_THAT(r.err, Catch::Contains("nope.png"));
    CHECK_FALSE(fs::exists(json));

    // With a model: the depth must be the colour image's size; with it, every pose has "icp".
    const std::string demo = std::string(NEMO_TESTS_DIR) + "/../weights/default/demo/";
    const std::string nemo = (dir / "a.nemo").string();
    r = test_util::run_nemo("encode --quiet --threads 2 --num-points 64 --out " + nemo + " " + demo +
                                "templates/template_0.png " + demo + "templates/template_1.png",
                            dir.string());
    REQUIRE(r.status == 0);
    const std::string with_model = "pose --quiet --threads 2 --nemo " + nemo + " --image " + demo +
                                   "scene.png --intrinsics 156.2,156.2,80,80 --box 66,76,127,137 "
                                   "--conf-threshold 0 --min-inlier-ratio 0 --json " + json;
    r = test_util::run_nemo(with_model + dep, dir.string());
    CHECK(r.status != 0);
    CHECK(one_line(r.err));
    CHECK_THAT(r.err, Catch::Contains("registered to the colour image"));
    CHECK_FALSE(fs::exists(json));
    test_util::write_png16((dir / "flat.png").string(), 160, 160, std::vector<uint16_t>(160 * 160, 3600));
    r = test_util::run_nemo(with_model + " --depth " + (dir / "flat.png").string(), dir.string());
    INFO(r.err);
    REQUIRE(r.status == 0);
    std::ifstream in2(json);
    const auto j2 = nlohmann::json::parse(in2);
    REQUIRE(j2["poses"].size() == 1);
    const auto& icp = j2["poses"][0]["icp"];
    CHECK(icp.contains("ok"));
    CHECK(icp.contains("T_before"));
    CHECK((icp["ok"] == true || icp.contains("reason")));
    fs::remove_all(dir);
}
#endif
