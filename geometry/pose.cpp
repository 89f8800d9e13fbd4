#include "geometry/pose.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>
#include <vector>

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "core/error.hpp"

namespace nemo::geometry {

CropMapping crop_mapping(const Box& box, int S, const Intrinsics& K) {
    const double w = box.width(), h = box.height();
    NEMO_CHECK(S >= 1, "crop_mapping: crop side S = ", S, " must be >= 1");
    NEMO_CHECK(std::isfinite(box.x0) && std::isfinite(box.y0) && std::isfinite(w) &&
                   std::isfinite(h) && w > 0,
               "crop box [", box.x0, ", ", box.y0, ", ", box.x1, ", ", box.y1,
               "] must be finite with a positive side");
    NEMO_CHECK(std::abs(w - h) <= 1e-6 * w, "crop box [", box.x0, ", ", box.y0, ", ", box.x1,
               ", ", box.y1, "] is not square (", w, " x ", h, ")");
    CropMapping m;
    m.scale = double(S) / w;
    m.u_offset = box.x0 * m.scale;
    m.v_offset = box.y0 * m.scale;
    m.K = {K.fx * m.scale, K.fy * m.scale, K.cx * m.scale, K.cy * m.scale};
    return m;
}

Pose4 invert_rigid(const Pose4& T) {
    // [R t; 0 1]^-1 = [R^T, -R^T t; 0 1]
    Pose4 inv{};
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) inv[i * 4 + j] = T[j * 4 + i];
        inv[i * 4 + 3] = -(T[0 * 4 + i] * T[3] + T[1 * 4 + i] * T[7] + T[2 * 4 + i] * T[11]);
    }
    inv[15] = 1;
    return inv;
}

namespace {

// RANSAC's minimal sample: AP3P on 4 points (3 and one to pick among its solutions), the
// kernel OpenCV's solvePnPRansac uses for its P3P flags. Its EPnP on 5 (the kernel for
// SQPnP) costs about twice as much per hypothesis and needs more draws.
constexpr int kSample = 4;
// Points of the preliminary test every hypothesis takes before it is scored.
constexpr int kPreliminary = 32;

std::string format_ratio(double ratio, double min_ratio) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "inlier ratio %.2f below %.2f", ratio, min_ratio);
    return buf;
}

// The standard RANSAC stopping rule (Fischler and Bolles; OpenCV's RANSACUpdateNumIters):
// the draws needed so that, with probability `confidence`, one sample of `kSample` points
// is all inliers when a fraction w of the points are; at most `cap`.
int draws_needed(double confidence, double w, int cap) {
    const double all_in = std::pow(w, kSample);
    if (all_in >= 1) return 1;
    const double n = std::log(1 - confidence) / std::log1p(-all_in);
    return std::isfinite(n) && n < cap ? std::max(1, int(std::ceil(n))) : cap;
}

struct Hypothesis {
    cv::Matx33d R;
    cv::Vec3d t;
};

// Whether X projects within sqrt(thr2) pixels of x (in front of the camera only).
bool reprojects(const Hypothesis& h, const cv::Point3f& X, const cv::Point2f& x, const Intrinsics& K,
                double thr2) {
    const cv::Vec3d c = h.R * cv::Vec3d(X.x, X.y, X.z) + h.t;
    if (!(c[2] > 0)) return false;
    const double du = K.fx * c[0] / c[2] + K.cx - x.x, dv = K.fy * c[1] / c[2] + K.cy - x.y;
    return du * du + dv * dv <= thr2;
}

struct Ransac {
    std::vector<uint8_t> inlier;  // of the best hypothesis, over all points; empty if none
    int hypotheses = 0;
    int64_t projections = 0;
};

// RANSAC with a bounded cost, whatever the maps hold. Each draw of kSample points gives a
// hypothesis; a preliminary test on kPreliminary points rejects, at the cost of those
// projections, a hypothesis that cannot be an acceptable pose (fewer inliers there than a
// third of what min_inlier_ratio expects: a pose at the minimum ratio fails it with
// probability ~0.1%); the others are scored on a fixed random subset of at most
// max_scored_points points, and the best inlier ratio so far sets the number of draws
// (draws_needed). A frame without the object (no hypothesis passes the test) thus costs
// ransac_iterations minimal solves and 32 projections each, below what a present object
// costs (bench/bench_pose.cpp).
Ransac ransac(const std::vector<cv::Point3f>& obj, const std::vector<cv::Point2f>& img,
              const Intrinsics& K, const PoseParams& params) {
    const int n = int(obj.size());
    cv::RNG rng(0x6e656d6f);  // fixed: the same maps give the same pose
    // The scoring order: a random permutation's first max_scored_points points.
    std::vector<int> order(static_cast<size_t>(n));
    std::iota(order.begin(), order.end(), 0);
    const int scored = std::min(n, std::max(params.max_scored_points, kPreliminary));
    for (int i = 0; i < scored; ++i) std::swap(order[size_t(i)], order[size_t(i + rng.uniform(0, n - i))]);
    order.resize(size_t(scored));
    const int preliminary = std::min(kPreliminary, scored);
    const int need = int(std::floor(preliminary * params.min_inlier_ratio / 3));
    const double thr2 = params.reprojection_error * params.reprojection_error;
    const cv::Matx33d Kc(K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1);

    Ransac r;
    Hypothesis best;
    int best_count = kSample - 1;  // a hypothesis must explain more than its own sample
    std::vector<cv::Point3f> o(kSample);
    std::vector<cv::Point2f> q(kSample);
    int idx[kSample];
    for (int draws = params.ransac_iterations; r.hypotheses < draws;) {
        ++r.hypotheses;
        for (int k = 0; k < kSample; ++k) {
            do idx[k] = rng.uniform(0, n);
            while (std::find(idx, idx + k, idx[k]) != idx + k);
            o[size_t(k)] = obj[size_t(idx[k])];
            q[size_t(k)] = img[size_t(idx[k])];
        }
        cv::Mat rvec, tvec;
        try {
            if (!cv::solvePnP(o, q, Kc, cv::noArray(), rvec, tvec, false, cv::SOLVEPNP_AP3P)) continue;
        } catch (const cv::Exception&) {
            continue;  // a degenerate sample
        }
        Hypothesis h;
        cv::Rodrigues(rvec, h.R);
        h.t = cv::Vec3d(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2));
        const auto inliers_among = [&](int from, int to) {
            int c = 0;
            for (int i = from; i < to; ++i)
                c += reprojects(h, obj[size_t(order[size_t(i)])], img[size_t(order[size_t(i)])], K, thr2);
            r.projections += to - from;
            return c;
        };
        int count = inliers_among(0, preliminary);
        if (count < need) continue;
        count += inliers_among(preliminary, scored);
        if (count > best_count) {
            best = h;
            best_count = count;
            draws = std::min(draws, draws_needed(params.ransac_confidence, double(count) / scored,
                                                 params.ransac_iterations));
        }
    }
    if (best_count < kSample) return r;
    r.inlier.resize(size_t(n));
    for (int i = 0; i < n; ++i) r.inlier[size_t(i)] = reprojects(best, obj[size_t(i)], img[size_t(i)], K, thr2);
    r.projections += n;
    return r;
}

}  // namespace

PoseResult estimate_pose(const Tensor& pts3d, const Tensor& conf, const Box& box,
                         const Intrinsics& K, const PoseParams& params) {
    NEMO_CHECK(pts3d.dim() == 3 && pts3d.size(2) == 3 && pts3d.size(0) == pts3d.size(1),
               "estimate_pose: pts3d must be [S, S, 3], got ", pts3d.shape_str());
    const int64_t S = pts3d.size(0);
    NEMO_CHECK(conf.dim() == 2 && conf.size(0) == S && conf.size(1) == S,
               "estimate_pose: conf must be [", S, ", ", S, "] like pts3d ",
               pts3d.shape_str(), ", got ", conf.shape_str());
    NEMO_CHECK(std::isfinite(K.fx) && std::isfinite(K.fy) && std::isfinite(K.cx) &&
                   std::isfinite(K.cy) && K.fx > 0 && K.fy > 0,
               "estimate_pose: intrinsics fx=", K.fx, " fy=", K.fy, " cx=", K.cx, " cy=", K.cy,
               " must be finite with positive focal lengths");
    NEMO_CHECK(params.min_points >= 5, "estimate_pose: min_points = ", params.min_points,
               " must be >= 5 (RANSAC's minimal sample)");
    NEMO_CHECK(params.ransac_iterations >= 1 && params.max_scored_points >= 1 && params.reprojection_error > 0 &&
                   std::isfinite(params.nemo_scale) && params.nemo_scale > 0,
               "estimate_pose: need ransac_iterations >= 1, max_scored_points >= 1, reprojection_error > 0 and a "
               "positive finite nemo_scale");
    const CropMapping map = crop_mapping(box, int(S), K);

    PoseResult res;
    const float* p = pts3d.data();
    const float* c = conf.data();
    int64_t bad_pts = 0, bad_conf = 0;
    for (int64_t i = 0; i < S * S; ++i) {
        if (!std::isfinite(c[i])) ++bad_conf;
        if (!std::isfinite(p[3 * i]) || !std::isfinite(p[3 * i + 1]) ||
            !std::isfinite(p[3 * i + 2]))
            ++bad_pts;
    }
    if (bad_pts || bad_conf) {
        // A decoder that emits NaN/Inf is broken; a pose from the rest would hide that.
        res.reason = "non-finite values in the decoded maps (" + std::to_string(bad_pts) +
                     " pixels in pts3d, " + std::to_string(bad_conf) + " in conf)";
        return res;
    }

    std::vector<cv::Point3f> obj;
    std::vector<cv::Point2f> img;
    // float, as numpy/torch compare a float32 map with a Python float: conf == 1.2f is not
    // above a threshold of 1.2
    const float threshold = float(params.conf_threshold);
    for (int64_t v = 0; v < S; ++v)
        for (int64_t u = 0; u < S; ++u) {
            const int64_t i = v * S + u;
            if (!(c[i] > threshold)) continue;
            obj.emplace_back(float(p[3 * i] * params.nemo_scale), float(p[3 * i + 1] * params.nemo_scale),
                             float(p[3 * i + 2] * params.nemo_scale));
            img.emplace_back(float(double(u) + map.u_offset), float(double(v) + map.v_offset));
        }
    res.valid_points = int(obj.size());
    if (res.valid_points < params.min_points) {
        res.reason = "too few confident points (" + std::to_string(res.valid_points) + " < " +
                     std::to_string(params.min_points) + ")";
        return res;
    }

    const Ransac r = ransac(obj, img, map.K, params);
    res.hypotheses = r.hypotheses;
    res.projections = r.projections;
    std::vector<cv::Point3d> obj_in;
    std::vector<cv::Point2d> img_in;
    for (size_t i = 0; i < r.inlier.size(); ++i)
        if (r.inlier[i]) {
            obj_in.emplace_back(obj[i]);
            img_in.emplace_back(img[i]);
        }
    if (obj_in.size() < size_t(kSample)) {
        res.reason = "RANSAC failed";
        return res;
    }
    // The final pose: SQPnP on every inlier of the best hypothesis (its inliers are the result's).
    const cv::Matx33d Kc(map.K.fx, 0, map.K.cx, 0, map.K.fy, map.K.cy, 0, 0, 1);
    cv::Mat rvec, tvec;
    try {
        if (!cv::solvePnP(obj_in, img_in, Kc, cv::noArray(), rvec, tvec, false, cv::SOLVEPNP_SQPNP)) {
            res.reason = "RANSAC failed";
            return res;
        }
    } catch (const cv::Exception& e) {
        res.reason = std::string("RANSAC failed: ") + e.what();
        return res;
    }
    res.inliers = int(obj_in.size());
    res.inlier_ratio = double(res.inliers) / double(res.valid_points);
    if (res.inlier_ratio < params.min_inlier_ratio) {
        res.reason = format_ratio(res.inlier_ratio, params.min_inlier_ratio);
        return res;
    }

    cv::Matx33d R;
    cv::Rodrigues(rvec, R);
    Pose4 T{};
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) T[i * 4 + j] = R(i, j);
        T[i * 4 + 3] = tvec.at<double>(i);
    }
    T[15] = 1;
    for (double x : T)
        if (!std::isfinite(x)) {
            res.reason = "RANSAC failed: non-finite pose";
            return res;
        }
    res.T = T;
    res.ok = true;
    return res;
}

}  // namespace nemo::geometry
