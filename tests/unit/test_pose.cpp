// Pose from a decoded crop: the crop/K mapping against hand-computed values, PnP against a
// known pose rendered into a crop pointmap, and every failure path with its reason.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include <opencv2/calib3d.hpp>

#include "core/error.hpp"
#include "geometry/pose.hpp"

using namespace nemo;
using namespace nemo::geometry;

TEST_CASE("pose: crop mapping matches hand-computed cases", "[geometry]") {
    const Intrinsics K{500, 520, 320, 240};
    {
        // side 200 -> s = 224 / 200 = 1.12
        CropMapping m = crop_mapping({100, 50, 300, 250}, 224, K);
        REQUIRE(m.scale == Approx(1.12).epsilon(1e-15));
        REQUIRE(m.u_offset == Approx(112.0).epsilon(1e-15));
        REQUIRE(m.v_offset == Approx(56.0).epsilon(1e-15));
        REQUIRE(m.K.fx == Approx(560.0).epsilon(1e-15));
        REQUIRE(m.K.fy == Approx(582.4).epsilon(1e-15));
        REQUIRE(m.K.cx == Approx(358.4).epsilon(1e-15));
        REQUIRE(m.K.cy == Approx(268.8).epsilon(1e-15));
    }
    {
        // the whole 224 image: identity
        CropMapping m = crop_mapping({0, 0, 224, 224}, 224, K);
        REQUIRE(m.scale == 1.0);
        REQUIRE(m.u_offset == 0.0);
        REQUIRE(m.v_offset == 0.0);
        REQUIRE(m.K.fx == 500.0);
        REQUIRE(m.K.cy == 240.0);
    }
    {
        // a box partly outside the image, side 448 -> s = 0.5
        CropMapping m = crop_mapping({-40, 10, 408, 458}, 224, K);
        REQUIRE(m.scale == 0.5);
        REQUIRE(m.u_offset == -20.0);
        REQUIRE(m.v_offset == 5.0);
        REQUIRE(m.K.fx == 250.0);
        REQUIRE(m.K.fy == 260.0);
        REQUIRE(m.K.cx == 160.0);
        REQUIRE(m.K.cy == 120.0);
    }
    REQUIRE_THROWS_WITH(crop_mapping({0, 0, 200, 201}, 224, K), Catch::Contains("not square"));
    REQUIRE_THROWS_WITH(crop_mapping({10, 0, 10, 0}, 224, K),
                        Catch::Contains("positive side"));
}

namespace {

// A scene: a sphere of radius `radius` (metres) centred at the object origin, seen by a
// camera K at object-to-camera pose (R, t); NeMO coordinates are metric / nemo_scale.
struct Scene {
    Intrinsics K{600, 610, 330, 245};
    Box box{263, 131, 463, 331};  // side 200 around the object's projection
    cv::Matx33d R;
    cv::Vec3d t{0.05, -0.02, 0.9};
    double radius = 0.1;
    double nemo_scale = 0.2;
    int S = 224;

    Scene() { cv::Rodrigues(cv::Vec3d(0.3, -0.5, 0.2), R); }
};

struct Rendered {
    Tensor pts3d, conf;
    int confident = 0;
};

// Renders the pointmap independently of the code under test: crop pixel (u, v) is the image
// point (x0 + u / s, y0 + v / s) of the original camera (the crop is the box resized by s).
// `noise_px` perturbs the pixel (in crop pixels) before back-projection; a fraction
// `outliers` of the confident pixels gets a random NeMO point instead.
Rendered render(const Scene& sc, double noise_px, double outliers, uint32_t seed) {
    std::mt19937 rng(seed);
    std::normal_distribution<double> noise(0.0, noise_px);
    std::uniform_real_distribution<double> uni(-1.0, 1.0);
    Rendered r{Tensor({sc.S, sc.S, 3}), Tensor({sc.S, sc.S})};
    const double s = sc.S / sc.box.width();
    for (int v = 0; v < sc.S; ++v)
        for (int u = 0; u < sc.S; ++u) {
            float* p = r.pts3d.data() + (v * sc.S + u) * 3;
            float& c = r.conf.data()[v * sc.S + u];
            const double x = sc.box.x0 + (u + noise(rng)) / s;
            const double y = sc.box.y0 + (v + noise(rng)) / s;
            const cv::Vec3d d((x - sc.K.cx) / sc.K.fx, (y - sc.K.cy) / sc.K.fy, 1.0);
            // |a d - t|^2 = radius^2, nearest root
            const double A = d.dot(d), B = -2 * d.dot(sc.t),
                         C = sc.t.dot(sc.t) - sc.radius * sc.radius;
            const double disc = B * B - 4 * A * C;
            if (disc <= 0) {
                c = 1.0f;  // below the 1.2 threshold; pts3d stays whatever
                p[0] = float(uni(rng));
                continue;
            }
            const double a = (-B - std::sqrt(disc)) / (2 * A);
            cv::Vec3d X = sc.R.t() * (a * d - sc.t) / sc.nemo_scale;
            if (std::abs(uni(rng)) < outliers)
                X = cv::Vec3d(uni(rng), uni(rng), uni(rng)) * (sc.radius / sc.nemo_scale);
            for (int k = 0; k < 3; ++k) p[k] = float(X[k]);
            c = 1.8f;
            ++r.confident;
        }
    return r;
}

PoseParams demo_params(const Scene& sc) {
    PoseParams p;
    p.conf_threshold = 1.2;  // tanh,1,2 confidence mode
    p.nemo_scale = sc.nemo_scale;
    return p;
}

double rotation_error_deg(const std::array<double, 16>& T, const cv::Matx33d& R) {
    double tr = 0;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) tr += T[i * 4 + j] * R(i, j);
    return std::acos(std::clamp((tr - 1) / 2, -1.0, 1.0)) * 180.0 / M_PI;
}

}  // namespace

TEST_CASE("pose: PnP recovers a known pose with 20% outliers and 0.5 px noise", "[geometry]") {
    Scene sc;
    Rendered r = render(sc, 0.5, 0.2, 1);
    REQUIRE(r.confident > 10000);
    PoseResult res = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, demo_params(sc));
    INFO(res.reason);
    REQUIRE(res.ok);
    REQUIRE(res.reason.empty());
    REQUIRE(res.valid_points == r.confident);
    REQUIRE(res.inlier_ratio == Approx(double(res.inliers) / res.valid_points));
    REQUIRE(res.inlier_ratio > 0.75);
    REQUIRE(res.inlier_ratio < 0.85);
    const double rot = rotation_error_deg(res.T, sc.R);
    const cv::Vec3d t(res.T[3], res.T[7], res.T[11]);
    const double trel = cv::norm(t - sc.t) / cv::norm(sc.t);
    INFO("rotation error " << rot << " deg, translation error " << trel * 100 << " %");
    REQUIRE(rot < 0.5);
    REQUIRE(trel < 0.01);
    REQUIRE(res.T[12] == 0.0);
    REQUIRE(res.T[15] == 1.0);
}

TEST_CASE("pose: noise-free correspondences give the pose to high precision", "[geometry]") {
    // Catches an off-by-half-pixel or wrong-K mapping that the noisy bound could absorb.
    Scene sc;
    Rendered r = render(sc, 0.0, 0.0, 2);
    PoseResult res = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, demo_params(sc));
    REQUIRE(res.ok);
    REQUIRE(res.inlier_ratio == 1.0);
    REQUIRE(rotation_error_deg(res.T, sc.R) < 1e-3);
    const cv::Vec3d t(res.T[3], res.T[7], res.T[11]);
    REQUIRE(cv::norm(t - sc.t) / cv::norm(sc.t) < 1e-5);
}

// The pose of OpenCV's solvePnPRansac (SQPnP, the paper's parameters), which estimate_pose
// called before it ran its own bounded RANSAC, on the same correspondences built here.
TEST_CASE("pose: a present object gives solvePnPRansac's pose", "[geometry]") {
    Scene sc;
    for (uint32_t seed : {4u, 5u, 6u}) {
        const Rendered r = render(sc, 0.5, 0.2, seed);
        const PoseParams params = demo_params(sc);
        const PoseResult res = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, params);
        REQUIRE(res.ok);
        // The same correspondences, built here: crop pixel (u, v) -> (u + x0 s, v + y0 s), K' = s K.
        const double s = sc.S / sc.box.width();
        std::vector<cv::Point3f> obj;
        std::vector<cv::Point2f> img;
        for (int v = 0; v < sc.S; ++v)
            for (int u = 0; u < sc.S; ++u) {
                const int i = v * sc.S + u;
                if (!(r.conf.data()[i] > 1.2f)) continue;
                const float* p = r.pts3d.data() + 3 * i;
                obj.emplace_back(float(p[0] * sc.nemo_scale), float(p[1] * sc.nemo_scale), float(p[2] * sc.nemo_scale));
                img.emplace_back(float(u + sc.box.x0 * s), float(v + sc.box.y0 * s));
            }
        const cv::Matx33d Ks(sc.K.fx * s, 0, sc.K.cx * s, 0, sc.K.fy * s, sc.K.cy * s, 0, 0, 1);
        cv::Mat rvec, tvec;
        std::vector<int> inliers;
        REQUIRE(cv::solvePnPRansac(obj, img, Ks, cv::noArray(), rvec, tvec, false, 500, 6.0f, 0.99999,
                                   inliers, cv::SOLVEPNP_SQPNP));
        cv::Matx33d R;
        cv::Rodrigues(rvec, R);
        const double rot = rotation_error_deg(res.T, R);
        const cv::Vec3d t(res.T[3], res.T[7], res.T[11]);
        const double dt = cv::norm(t - cv::Vec3d(tvec)) / cv::norm(cv::Vec3d(tvec));
        const double to_truth = rotation_error_deg(res.T, sc.R), cv_to_truth = rotation_error_deg(
            {R(0, 0), R(0, 1), R(0, 2), 0, R(1, 0), R(1, 1), R(1, 2), 0, R(2, 0), R(2, 1), R(2, 2), 0, 0, 0, 0, 1}, sc.R);
        INFO("seed " << seed << ": rotation " << rot << " deg, translation " << dt * 100 << " %, inliers "
                     << res.inliers << " vs " << inliers.size() << "; to the truth " << to_truth << " vs "
                     << cv_to_truth << " deg");
        // Measured over these seeds: at most 0.16 deg and 0.022 % apart, inlier counts 6 apart
        // in 14,500; each within 0.14 deg of the truth. The sphere's rotation is weakly
        // determined, and the two refits see inlier sets that differ by a few outliers that
        // happen to reproject within 6 px.
        CHECK(rot < 0.3);
        CHECK(dt < 1e-3);
        CHECK(std::abs(res.inliers - int(inliers.size())) < 0.001 * res.valid_points);
        CHECK(to_truth < 0.5);  // the bound of the known-pose test above
        CHECK(cv_to_truth < 0.5);
    }
}

// Maps of no object: every pixel confident, NeMO points at random. RANSAC draws its 500
// hypotheses, and each is refused by the preliminary test: the frame costs fewer
// projections than a present object's (which scores few hypotheses, then every point).
TEST_CASE("pose: a frame without the object is rejected at a bounded cost", "[geometry]") {
    Scene sc;
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
    Tensor pts3d({sc.S, sc.S, 3}), conf({sc.S, sc.S});
    for (float& x : pts3d.values()) x = uni(rng);
    for (float& c : conf.values()) c = 1.8f;
    const PoseParams params = demo_params(sc);
    const PoseResult absent = estimate_pose(pts3d, conf, sc.box, sc.K, params);
    CHECK_FALSE(absent.ok);
    CHECK(absent.valid_points == sc.S * sc.S);
    CHECK(absent.hypotheses == params.ransac_iterations);
    INFO("absent: " << absent.projections << " projections");
    // At most the preliminary test's 32 points per hypothesis, and the odd one scored in full.
    CHECK(absent.projections <= int64_t(params.ransac_iterations) * 32 + 5 * params.max_scored_points);
    const Rendered r = render(sc, 0.5, 0.2, 8);
    const PoseResult present = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, params);
    REQUIRE(present.ok);
    INFO("present: " << present.hypotheses << " hypotheses, " << present.projections << " projections");
    CHECK(present.hypotheses < 100);
    CHECK(absent.projections < present.projections);
}

TEST_CASE("pose: failures say why", "[geometry]") {
    Scene sc;
    Rendered r = render(sc, 0.5, 0.2, 3);

    SECTION("too few confident points") {
        // keep exactly 255 confident pixels
        int kept = 0;
        for (float& c : r.conf.values())
            if (c > 1.2f && ++kept > 255) c = 1.0f;
        PoseResult res = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, demo_params(sc));
        REQUIRE_FALSE(res.ok);
        REQUIRE(res.valid_points == 255);
        REQUIRE(res.reason == "too few confident points (255 < 256)");
    }
    SECTION("threshold is strict and compared in float, like the reference") {
        // float(1.2) > 1.2 in double, but numpy/torch compare float32 maps in float32
        for (float& c : r.conf.values()) c = c > 1.2f ? 1.2f : c;
        PoseResult res = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, demo_params(sc));
        REQUIRE(res.reason == "too few confident points (0 < 256)");
    }
    SECTION("inlier ratio below the minimum") {
        PoseParams p = demo_params(sc);
        p.min_inlier_ratio = 0.9;  // about 80% are inliers
        PoseResult res = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, p);
        REQUIRE_FALSE(res.ok);
        REQUIRE(res.inliers > 0);
        REQUIRE_THAT(res.reason, Catch::StartsWith("inlier ratio 0.") &&
                                     Catch::EndsWith(" below 0.90"));
        REQUIRE(res.T[3] == 0.0);  // no pose handed out
    }
    SECTION("non-finite pts3d or conf") {
        r.pts3d.data()[3 * 500 + 1] = std::numeric_limits<float>::quiet_NaN();
        r.conf.data()[7] = std::numeric_limits<float>::infinity();
        PoseResult res = estimate_pose(r.pts3d, r.conf, sc.box, sc.K, demo_params(sc));
        REQUIRE_FALSE(res.ok);
        REQUIRE(res.reason ==
                "non-finite values in the decoded maps (1 pixels in pts3d, 1 in conf)");
    }
    SECTION("non-square box is an error") {
        Box b = sc.box;
        b.x1 += 1;
        REQUIRE_THROWS_WITH(estimate_pose(r.pts3d, r.conf, b, sc.K, demo_params(sc)),
                            Catch::Contains("not square"));
    }
    SECTION("wrong shapes are errors") {
        REQUIRE_THROWS_WITH(estimate_pose(Tensor({224, 224, 2}), r.conf, sc.box, sc.K),
                            Catch::Contains("pts3d must be [S, S, 3]"));
        REQUIRE_THROWS_WITH(estimate_pose(r.pts3d, Tensor({224, 223}), sc.box, sc.K),
                            Catch::Contains("conf must be [224, 224]"));
    }
}

TEST_CASE("pose: invert_rigid inverts", "[geometry]") {
    Scene sc;
    std::array<double, 16> T{};
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) T[i * 4 + j] = sc.R(i, j);
        T[i * 4 + 3] = sc.t[i];
    }
    T[15] = 1;
    const std::array<double, 16> inv = invert_rigid(T);
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) {
            double v = 0;
            for (int k = 0; k < 4; ++k) v += T[i * 4 + k] * inv[k * 4 + j];
            REQUIRE(v == Approx(i == j ? 1.0 : 0.0).margin(1e-12));
        }
}
