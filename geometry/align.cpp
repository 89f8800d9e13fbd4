#include "geometry/align.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "core/error.hpp"

namespace nemo::geometry {
namespace {

using Mat3 = std::array<double, 9>;
using Vec3 = std::array<double, 3>;

Mat3 rot_of(const Pose4& T) {
    return {T[0], T[1], T[2], T[4], T[5], T[6], T[8], T[9], T[10]};
}
Vec3 trans_of(const Pose4& T) { return {T[3], T[7], T[11]}; }

Mat3 matmul(const Mat3& A, const Mat3& B) {
    Mat3 C{};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            for (int k = 0; k < 3; ++k) C[i * 3 + j] += A[i * 3 + k] * B[k * 3 + j];
    return C;
}
Mat3 transpose(const Mat3& A) {
    return {A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8]};
}
Vec3 matvec(const Mat3& A, const Vec3& v) {
    return {A[0] * v[0] + A[1] * v[1] + A[2] * v[2], A[3] * v[0] + A[4] * v[1] + A[5] * v[2],
            A[6] * v[0] + A[7] * v[1] + A[8] * v[2]};
}
double norm(const Vec3& v) { return std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

// Rotation -> axis-angle (log map), stable near 0 and near pi.
Vec3 rotation_to_axis_angle(const Mat3& R) {
    const double c = std::clamp((R[0] + R[4] + R[8] - 1) / 2, -1.0, 1.0);
    const double theta = std::acos(c);
    const Vec3 vee{R[7] - R[5], R[2] - R[6], R[3] - R[1]};  // 2 sin(theta) * axis
    if (theta < 1e-3) {
        const double f = 0.5 * (1 + theta * theta / 6);  // theta / (2 sin theta)
        return {f * vee[0], f * vee[1], f * vee[2]};
    }
    if (M_PI - theta > 1e-3) {
        const double f = theta / (2 * std::sin(theta));
        return {f * vee[0], f * vee[1], f * vee[2]};
    }
    // near pi: (R + R^T)/2 - c I = (1 - c) k k^T; take its largest column, sign from vee
    Mat3 B{};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) B[i * 3 + j] = (R[i * 3 + j] + R[j * 3 + i]) / 2 - (i == j) * c;
    int col = 0;
    for (int i = 1; i < 3; ++i)
        if (B[i * 3 + i] > B[col * 3 + col]) col = i;
    Vec3 k{B[col], B[3 + col], B[6 + col]};
    const double n = norm(k);
    double sign = (k[0] * vee[0] + k[1] * vee[1] + k[2] * vee[2]) < 0 ? -1 : 1;
    return {sign * theta * k[0] / n, sign * theta * k[1] / n, sign * theta * k[2] / n};
}

double huber(double x, double delta) {
    const double a = std::abs(x);
    return a <= delta ? 0.5 * x * x : delta * (a - 0.5 * delta);
}
double huber_grad(double x, double delta) { return std::clamp(x, -delta, delta); }

// Coefficients of R(r) = cos(phi) I + a [r]x + b r r^T, phi = |r|, and their derivatives
// divided by phi (alpha = a'/phi, beta = b'/phi); Taylor series near 0 where the closed
// forms cancel.
struct RodriguesCoeffs {
    double cos_phi, a, b, alpha, beta;
};
RodriguesCoeffs rodrigues_coeffs(const Vec3& r) {
    const double p2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2], phi = std::sqrt(p2);
    RodriguesCoeffs k;
    k.cos_phi = std::cos(phi);
    if (phi < 1e-2) {
        const double p4 = p2 * p2;
        k.a = 1 - p2 / 6 + p4 / 120;
        k.b = 0.5 - p2 / 24 + p4 / 720;
        k.alpha = -1.0 / 3 + p2 / 30 - p4 / 840;
        k.beta = -1.0 / 12 + p2 / 180 - p4 / 6720;
    } else {
        const double s = std::sin(phi);
        k.a = s / phi;
        k.b = (1 - k.cos_phi) / p2;
        k.alpha = (phi * k.cos_phi - s) / (p2 * phi);
        k.beta = (phi * s - 2 * (1 - k.cos_phi)) / (p2 * p2);
    }
    return k;
}

// The k templates whose own correction agrees best with all templates; returns their
// indices (best first) and that best correction.
std::vector<int> select_best(const std::vector<Pose4>& T_est, const std::vector<Pose4>& T_gt,
                             int k, Mat3& best_correction) {
    const size_t m = T_est.size();
    std::vector<double> score(m);
    std::vector<Mat3> corr(m);
    for (size_t i = 0; i < m; ++i) {
        corr[i] = matmul(transpose(rot_of(T_est[i])), rot_of(T_gt[i]));
        std::vector<double> err(m);
        for (size_t j = 0; j < m; ++j)
            err[j] = rotation_angle_between(matmul(rot_of(T_est[j]), corr[i]), rot_of(T_gt[j]));
        std::nth_element(err.begin(), err.begin() + m / 2, err.end());
        score[i] = err[m / 2];
    }
    std::vector<int> order(m);
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return score[a] < score[b]; });
    order.resize(std::min<size_t>(m, size_t(k)));
    best_correction = corr[order[0]];
    return order;
}

}  // namespace

std::array<double, 9> axis_angle_to_rotation(const std::array<double, 3>& r) {
    const RodriguesCoeffs k = rodrigues_coeffs(r);
    Mat3 R{};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) R[i * 3 + j] = (i == j) * k.cos_phi + k.b * r[i] * r[j];
    // + a [r]x
    R[1] -= k.a * r[2];
    R[2] += k.a * r[1];
    R[3] += k.a * r[2];
    R[5] -= k.a * r[0];
    R[6] -= k.a * r[1];
    R[7] += k.a * r[0];
    return R;
}

double rotation_angle_between(const std::array<double, 9>& A, const std::array<double, 9>& B) {
    double tr = 0;  // tr(A^T B)
    for (int i = 0; i < 9; ++i) tr += A[i] * B[i];
    return std::acos(std::clamp((tr - 1) / 2, -1.0, 1.0));
}

double alignment_loss(const std::array<double, 7>& x, const std::vector<Pose4>& T_est,
                      const std::vector<Pose4>& T_gt, const AlignParams& params,
                      std::array<double, 7>* grad) {
    NEMO_CHECK(T_est.size() == T_gt.size() && !T_est.empty(), "alignment_loss: ", T_est.size(),
               " estimated and ", T_gt.size(), " ground-truth poses");
    const double m = double(T_est.size()), delta = params.huber_delta,
                 D = params.translation_divisor;
    const double s = std::exp(x[0]);
    const Vec3 r{x[1], x[2], x[3]}, t{x[4], x[5], x[6]};
    const RodriguesCoeffs rc = rodrigues_coeffs(r);
    const Mat3 R = axis_angle_to_rotation(r);
    double loss = 0;
    if (grad) grad->fill(0);
    for (size_t i = 0; i < T_est.size(); ++i) {
        const Mat3 Re = rot_of(T_est[i]), Rg = rot_of(T_gt[i]);
        // rotation: theta = acos((tr(A R) - 1) / 2), A = G^T R_est
        const Mat3 A = matmul(transpose(Rg), Re);
        const Mat3 AR = matmul(A, R);
        const double c = std::clamp((AR[0] + AR[4] + AR[8] - 1) / 2, -1.0, 1.0);
        const double theta = std::acos(c);
        loss += huber(theta, delta) / m;
        // translation: e = s (R_est t + t_est) - g
        const Vec3 q = matvec(Re, t), te = trans_of(T_est[i]), g = trans_of(T_gt[i]);
        const Vec3 u{q[0] + te[0], q[1] + te[1], q[2] + te[2]};
        const Vec3 e{s * u[0] - g[0], s * u[1] - g[1], s * u[2] - g[2]};
        const double eps = norm(e);
        loss += huber(eps / D, delta) / m;
        if (!grad) continue;

        // dL/dc = h'(theta) * dtheta/dc / m, dtheta/dc = -1/sin(theta); h'(theta)/sin(theta)
        // -> 1 as theta -> 0 in the quadratic zone, so use theta/sin(theta) there.
        const double sin_t = std::max(std::sqrt(std::max(0.0, 1 - c * c)), 1e-12);
        const double ratio = theta < 1e-4 ? 1 + theta * theta / 6 : theta / sin_t;
        const double hp_over_sin = theta <= delta ? ratio : delta / sin_t;
        const double dL_dc = -hp_over_sin / m;
        // f(r) = tr(A R(r)) = cos(phi) tr A + a w.r + b r^T A r, with tr(A [r]x) = w.r
        const double trA = A[0] + A[4] + A[8];
        const Vec3 w{A[5] - A[7], A[6] - A[2], A[1] - A[3]};
        const double wr = w[0] * r[0] + w[1] * r[1] + w[2] * r[2];
        const Vec3 Ar = matvec(A, r), Atr = matvec(transpose(A), r);
        const double rAr = r[0] * Ar[0] + r[1] * Ar[1] + r[2] * Ar[2];
        // grad f = -a trA r + alpha (w.r) r + a w + beta (r^T A r) r + b (A + A^T) r
        for (int j = 0; j < 3; ++j) {
            const double df = (-rc.a * trA + rc.alpha * wr + rc.beta * rAr) * r[j] + rc.a * w[j] +
                              rc.b * (Ar[j] + Atr[j]);
            (*grad)[1 + j] += dL_dc * 0.5 * df;  // c = (f - 1) / 2
        }
        // dL/de = h'(eps/D) / (D m) * e / eps; in the quadratic zone that is e / (D^2 m)
        const double x_t = eps / D;
        const double coef = x_t <= delta ? 1 / (D * D * m) : huber_grad(x_t, delta) / (D * m * eps);
        const Vec3 ge{coef * e[0], coef * e[1], coef * e[2]};
        // e = s u(t): dL/dlog s = s (ge . u); dL/dt = s R_est^T ge
        (*grad)[0] += s * (ge[0] * u[0] + ge[1] * u[1] + ge[2] * u[2]);
        const Vec3 gt = matvec(transpose(Re), ge);
        for (int j = 0; j < 3; ++j) (*grad)[4 + j] += s * gt[j];
    }
    return loss;
}

Alignment align_poses(const std::vector<Pose4>& T_est, const std::vector<Pose4>& T_gt,
                      const AlignParams& params) {
    NEMO_CHECK(T_est.size() == T_gt.size() && !T_est.empty(), "align_poses: ", T_est.size(),
               " estimated and ", T_gt.size(), " ground-truth poses (need the same number > 0)");
    NEMO_CHECK(params.k >= 1 && params.iterations >= 0 && params.learning_rate > 0 &&
                   params.huber_delta > 0 && params.translation_divisor > 0,
               "align_poses: need k >= 1, iterations >= 0 and positive learning rate, Huber "
               "delta and translation divisor");
    for (size_t i = 0; i < T_est.size(); ++i)
        for (int j = 0; j < 16; ++j)
            NEMO_CHECK(std::isfinite(T_est[i][j]) && std::isfinite(T_gt[i][j]),
                       "align_poses: pose ", i, " is not finite");

    Alignment out;
    Mat3 C;
    out.used = select_best(T_est, T_gt, params.k, C);
    std::vector<Pose4> est, gt;
    double sum_gt = 0, sum_est = 0;
    for (int i : out.used) {
        est.push_back(T_est[size_t(i)]);
        gt.push_back(T_gt[size_t(i)]);
        sum_gt += norm(trans_of(T_gt[size_t(i)]));
        sum_est += norm(trans_of(T_est[size_t(i)]));
    }
    NEMO_CHECK(sum_gt > 0 && sum_est > 0, "align_poses: translations are all zero, the scale is "
               "undefined");

    const Vec3 r0 = rotation_to_axis_angle(C);
    std::array<double, 7> x{std::log(sum_gt / sum_est), r0[0], r0[1], r0[2], 0, 0, 0};
    std::array<double, 7> m1{}, m2{}, g{}, best = x;
    double best_loss = alignment_loss(x, est, gt, params, nullptr);
    const double b1 = 0.9, b2 = 0.999, adam_eps = 1e-8;  // torch.optim.Adam defaults
    for (int it = 1; it <= params.iterations; ++it) {
        const double L = alignment_loss(x, est, gt, params, &g);
        if (L < best_loss) {
            best_loss = L;
            best = x;
        }
        const double c1 = 1 - std::pow(b1, it), c2 = 1 - std::pow(b2, it);
        for (int j = 0; j < 7; ++j) {
            m1[j] = b1 * m1[j] + (1 - b1) * g[j];
            m2[j] = b2 * m2[j] + (1 - b2) * g[j] * g[j];
            x[j] -= params.learning_rate * (m1[j] / c1) / (std::sqrt(m2[j] / c2) + adam_eps);
        }
    }
    const double L_final = alignment_loss(x, est, gt, params, nullptr);
    if (L_final < best_loss) {
        best_loss = L_final;
        best = x;
    }
    out.scale = std::exp(best[0]);
    out.r = {best[1], best[2], best[3]};
    out.R = axis_angle_to_rotation(out.r);
    out.t = {best[4], best[5], best[6]};
    out.loss = best_loss;
    return out;
}

Pose4 apply_alignment(const Alignment& a, const Pose4& T_est) {
    const Mat3 Re = rot_of(T_est);
    const Mat3 R = matmul(Re, a.R);
    const Vec3 q = matvec(Re, a.t), te = trans_of(T_est);
    Pose4 T{};
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) T[i * 4 + j] = R[i * 3 + j];
        T[i * 4 + 3] = a.scale * (q[i] + te[i]);
    }
    T[15] = 1;
    return T;
}

}  // namespace nemo::geometry
