// Alignment (supplementary Algorithm 1): Rodrigues against OpenCV, the analytic gradient
// against central differences, and recovery of a known similarity from noisy poses with
// outliers.
#include <catch2/catch.hpp>

#include <cmath>
#include <random>

#include <opencv2/calib3d.hpp>

#include "core/error.hpp"
#include "geometry/align.hpp"

using namespace nemo;
using namespace nemo::geometry;

namespace {

using Mat3 = std::array<double, 9>;
using Vec3 = std::array<double, 3>;

Mat3 cv_rodrigues(const Vec3& r) {
    cv::Matx33d R;
    cv::Rodrigues(cv::Vec3d(r[0], r[1], r[2]), R);
    return {R(0, 0), R(0, 1), R(0, 2), R(1, 0), R(1, 1), R(1, 2), R(2, 0), R(2, 1), R(2, 2)};
}

cv::Matx33d to_cv(const Mat3& A) {
    return {A[0], A[1], A[2], A[3], A[4], A[5], A[6], A[7], A[8]};
}

Vec3 random_axis_angle(std::mt19937& rng, double angle) {
    std::normal_distribution<double> n(0, 1);
    Vec3 a{n(rng), n(rng), n(rng)};
    const double l = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    return {a[0] / l * angle, a[1] / l * angle, a[2] / l * angle};
}

Pose4 make_pose(const cv::Matx33d& R, const cv::Vec3d& t) {
    Pose4 T{};
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) T[i * 4 + j] = R(i, j);
        T[i * 4 + 3] = t[i];
    }
    T[15] = 1;
    return T;
}

// Ground truth in millimetres, estimates in NeMO units related by a known similarity:
// G_i = R_i C, g_i = s (R_i t + t_i)  =>  R_i = G_i C^T, t_i = g_i / s - R_i t.
struct Problem {
    std::vector<Pose4> est, gt;
    cv::Matx33d C;
    double s;
    cv::Vec3d t;
};

Problem make_problem(uint32_t seed, const Vec3& r_true, double s, const cv::Vec3d& t_true,
                     int n, int outliers, double rot_noise_deg, double trans_noise_nemo) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> uni(-1, 1), ang(0.1, 3.0);
    std::normal_distribution<double> gauss(0, 1);
    Problem p;
    p.C = to_cv(cv_rodrigues(r_true));
    p.s = s;
    p.t = t_true;
    for (int i = 0; i < n; ++i) {
        const cv::Matx33d G = to_cv(cv_rodrigues(random_axis_angle(rng, ang(rng))));
        const cv::Vec3d g(100 * uni(rng), 100 * uni(rng), 700 + 200 * uni(rng));
        cv::Matx33d Re = G * p.C.t();
        const cv::Matx33d noise =
            to_cv(cv_rodrigues(random_axis_angle(rng, rot_noise_deg * M_PI / 180)));
        Re = i < outliers ? to_cv(cv_rodrigues(random_axis_angle(rng, ang(rng)))) : Re * noise;
        cv::Vec3d te = g / s - Re * t_true;
        for (int k = 0; k < 3; ++k) te[k] += trans_noise_nemo * gauss(rng);
        p.est.push_back(make_pose(Re, te));
        p.gt.push_back(make_pose(G, g));
    }
    return p;
}

}  // namespace

TEST_CASE("align: Rodrigues matches OpenCV, near 0 and near pi too", "[geometry]") {
    std::mt19937 rng(11);
    for (double angle : {0.0, 1e-9, 1e-5, 5e-3, 0.011, 0.5, 2.0, M_PI - 1e-4, M_PI}) {
        const Vec3 r = random_axis_angle(rng, angle);
        const Mat3 ours = axis_angle_to_rotation(r), ref = cv_rodrigues(r);
        for (int i = 0; i < 9; ++i) REQUIRE(ours[i] == Approx(ref[i]).margin(1e-14));
    }
    const Mat3 A = cv_rodrigues({0.1, 0.2, 0.3}), B = cv_rodrigues({0.1, 0.2, 0.3 + 0.25});
    REQUIRE(rotation_angle_between(A, A) == Approx(0).margin(1e-7));
    // not the same axis, so compare with OpenCV's angle of A^T B
    cv::Vec3d rel;
    cv::Rodrigues(to_cv(A).t() * to_cv(B), rel);
    REQUIRE(rotation_angle_between(A, B) == Approx(cv::norm(rel)).epsilon(1e-10));
}

TEST_CASE("align: analytic gradient matches central differences", "[geometry]") {
    const Problem p = make_problem(3, {0.4, -1.1, 0.7}, 250.0, {0.1, -0.2, 0.05}, 7, 2, 3.0, 0.02);
    std::mt19937 rng(4);
    std::uniform_real_distribution<double> uni(-1, 1);
    AlignParams params;
    // points: generic, tiny rotation vector (series branch), near the solution, far away
    // (Huber linear zones), and a small Huber delta (both zones mixed)
    std::vector<std::array<double, 7>> xs{
        {std::log(200.0), 0.3, -0.8, 0.5, 0.05, 0.1, -0.1},
        {std::log(260.0), 1e-4, -3e-4, 2e-4, 0.0, 0.0, 0.0},
        {std::log(250.0), 0.4, -1.1, 0.7, 0.1, -0.2, 0.05},
        {std::log(50.0), 2.0, 1.0, -0.5, 1.0, 1.0, -1.0},
    };
    for (int trial = 0; trial < 2; ++trial) {
        params.huber_delta = trial == 0 ? 1.0 : 0.2;
        for (const auto& x : xs) {
            std::array<double, 7> g;
            alignment_loss(x, p.est, p.gt, params, &g);
            for (int j = 0; j < 7; ++j) {
                const double h = 1e-6;
                auto xp = x, xm = x;
                xp[j] += h;
                xm[j] -= h;
                const double fd = (alignment_loss(xp, p.est, p.gt, params, nullptr) -
                                   alignment_loss(xm, p.est, p.gt, params, nullptr)) /
                                  (2 * h);
                INFO("delta " << params.huber_delta << " x[0] " << x[0] << " component " << j);
                REQUIRE(g[j] == Approx(fd).epsilon(1e-5).margin(1e-8));
            }
        }
    }
}

TEST_CASE("align: recovers a known similarity from noisy poses with outliers", "[geometry]") {
    const Vec3 r_true{0.9, -1.4, 0.6};  // about 1.8 rad
    const cv::Vec3d t_true(0.12, -0.25, 0.07);
    const double s_true = 250.0;  // millimetres per NeMO unit
    // 12 templates, 3 with random rotations; 0.5 deg rotation noise, 1 mm translation noise
    const Problem p = make_problem(7, r_true, s_true, t_true, 12, 3, 0.5, 1.0 / s_true);
    const Alignment a = align_poses(p.est, p.gt);
    REQUIRE(a.used.size() == 5);
    for (int i : a.used) REQUIRE(i >= 3);  // no outlier among the k best
    const Mat3 C_true = cv_rodrigues(r_true);
    const double rot_err_deg = rotation_angle_between(a.R, C_true) * 180 / M_PI;
    const double t_err = cv::norm(cv::Vec3d(a.t[0], a.t[1], a.t[2]) - t_true);
    INFO("rotation " << rot_err_deg << " deg, scale " << a.scale << ", t error " << t_err
                     << ", loss " << a.loss);
    REQUIRE(rot_err_deg < 0.5);
    REQUIRE(std::abs(a.scale / s_true - 1) < 0.01);
    REQUIRE(t_err < 0.01);  // NeMO units: 2.5 mm
    // the aligned poses of the inliers match the ground truth
    for (int i = 3; i < 12; ++i) {
        const Pose4 T = apply_alignment(a, p.est[size_t(i)]);
        const Mat3 R{T[0], T[1], T[2], T[4], T[5], T[6], T[8], T[9], T[10]};
        const Mat3 G{p.gt[i][0], p.gt[i][1], p.gt[i][2], p.gt[i][4], p.gt[i][5],
                     p.gt[i][6], p.gt[i][8], p.gt[i][9], p.gt[i][10]};
        REQUIRE(rotation_angle_between(R, G) * 180 / M_PI < 2.0);
        for (int k = 0; k < 3; ++k) REQUIRE(T[k * 4 + 3] == Approx(p.gt[i][k * 4 + 3]).margin(5.0));
    }
}

TEST_CASE("align: exact data near a half-turn is recovered by the initialisation", "[geometry]") {
    // noise-free, so the best per-template correction is exact; 0 iterations checks the log
    // map near pi and the selection without Adam's help
    const Vec3 r_true{0.0, M_PI - 1e-4, 0.0};
    const Problem p = make_problem(9, r_true, 10.0, {0.0, 0.0, 0.0}, 6, 0, 0.0, 0.0);
    AlignParams params;
    params.iterations = 0;
    const Alignment a = align_poses(p.est, p.gt, params);
    REQUIRE(rotation_angle_between(a.R, cv_rodrigues(r_true)) < 1e-6);
    REQUIRE(a.scale == Approx(10.0).epsilon(1e-12));
    REQUIRE(a.loss == Approx(0).margin(1e-12));
}

TEST_CASE("align: bad inputs are errors", "[geometry]") {
    REQUIRE_THROWS_WITH(align_poses({}, {}), Catch::Contains("same number > 0"));
    Pose4 I{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    REQUIRE_THROWS_WITH(align_poses({I}, {I, I}), Catch::Contains("1 estimated and 2"));
    REQUIRE_THROWS_WITH(align_poses({I}, {I}), Catch::Contains("scale is undefined"));
    Pose4 bad = I;
    bad[3] = NAN;
    REQUIRE_THROWS_WITH(align_poses({bad}, {I}), Catch::Contains("not finite"));
}
