#pragma once
// Alignment of the NeMO frame with a ground-truth object frame (paper, supplementary
// Algorithm 1), needed only to evaluate against ground truth.
//
// Model: for template i with estimated object-to-camera pose (R_i, t_i) (NeMO units) and
// ground truth (G_i, g_i), the corrected pose is
//     R^_i = R_i R(r),   t^_i = s (R_i t + t_i),
// i.e. T^_i = T_est_i * [R(r) t; 0 1] with the translation then scaled by s. Equivalently a
// ground-truth object point x maps to the NeMO point R(r) x / s + t.
// Loss: L = mean_i Huber(theta_i) + mean_i Huber(eps_i / translation_divisor), theta_i the
// angle between R^_i and G_i (radians), eps_i = |t^_i - g_i| (ground-truth units; the
// paper's /10 takes BOP millimetres to centimetres). Minimised with Adam over
// (log s, r, t), keeping the best parameters seen; the gradient is analytic.
//
// Choices the paper leaves open (documented here, not guessed silently):
// - "k best estimates with lowest initial rotation error": every template i proposes the
//   correction C_i = R_i^T G_i that makes it exact; its error is the median over all
//   templates j of angle(R_j C_i, G_j). The k templates with the lowest error are fitted.
// - The rotation starts at the best proposal instead of r = 0 (r = 0 assumes frames that
//   are already roughly aligned, which a NeMO frame, fixed by the anchor camera, is not).
// - The scale starts at mean |g_i| / mean |t_i| over the k templates and is optimised as
//   log s, so Adam's step is relative (s can be in the hundreds for millimetres).
// - iterations, learning rate and Huber delta are not given in the paper.
#include <array>
#include <vector>

#include "geometry/pose.hpp"

namespace nemo::geometry {

struct AlignParams {
    int k = 5;                          // paper
    int iterations = 3000;
    double learning_rate = 1e-2;        // Adam, torch defaults otherwise
    double huber_delta = 1.0;           // torch HuberLoss default
    double translation_divisor = 10.0;  // paper
};

struct Alignment {
    double scale = 1;
    std::array<double, 3> r{};                         // axis-angle of R
    std::array<double, 9> R{1, 0, 0, 0, 1, 0, 0, 0, 1};  // row-major
    std::array<double, 3> t{};                         // offset in NeMO units
    double loss = 0;                                   // best loss reached
    std::vector<int> used;                             // templates fitted (the k best)
};

// Fits the alignment; T_est and T_gt are object-to-camera poses of the same templates.
Alignment align_poses(const std::vector<Pose4>& T_est, const std::vector<Pose4>& T_gt,
                      const AlignParams& params = {});

// The corrected pose of an estimate: [R_est R, s (R_est t + t_est)].
Pose4 apply_alignment(const Alignment& a, const Pose4& T_est);

// The loss above at x = (log s, r0, r1, r2, t0, t1, t2) over all given pairs, and, if grad
// is not null, its analytic gradient with respect to x.
double alignment_loss(const std::array<double, 7>& x, const std::vector<Pose4>& T_est,
                      const std::vector<Pose4>& T_gt, const AlignParams& params,
                      std::array<double, 7>* grad);

// Rodrigues: axis-angle -> row-major rotation matrix; and the angle between two rotations.
std::array<double, 9> axis_angle_to_rotation(const std::array<double, 3>& r);
double rotation_angle_between(const std::array<double, 9>& A, const std::array<double, 9>& B);

}  // namespace nemo::geometry
