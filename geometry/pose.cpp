#include "geometry/pose.hpp"

#include <cmath>
#include <cstdio>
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

std::string format_ratio(double ratio, double min_ratio) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "inlier ratio %.2f below %.2f", ratio, min_ratio);
    return buf;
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
    NEMO_CHECK(params.ransac_iterations >= 1 && params.reprojection_error > 0 &&
                   std::isfinite(params.nemo_scale) && params.nemo_scale > 0,
               "estimate_pose: need ransac_iterations >= 1, reprojection_error > 0 and a "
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

    std::vector<cv::Point3d> obj;
    std::vector<cv::Point2d> img;
    // float, as numpy/torch compare a float32 map with a Python float: conf == 1.2f is not
    // above a threshold of 1.2
    const float threshold = float(params.conf_threshold);
    for (int64_t v = 0; v < S; ++v)
        for (int64_t u = 0; u < S; ++u) {
            const int64_t i = v * S + u;
            if (!(c[i] > threshold)) continue;
            obj.emplace_back(p[3 * i] * params.nemo_scale, p[3 * i + 1] * params.nemo_scale,
                             p[3 * i + 2] * params.nemo_scale);
            img.emplace_back(double(u) + map.u_offset, double(v) + map.v_offset);
        }
    res.valid_points = int(obj.size());
    if (res.valid_points < params.min_points) {
        res.reason = "too few confident points (" + std::to_string(res.valid_points) + " < " +
                     std::to_string(params.min_points) + ")";
        return res;
    }

    const cv::Matx33d Kc(map.K.fx, 0, map.K.cx, 0, map.K.fy, map.K.cy, 0, 0, 1);
    cv::Mat rvec, tvec;
    std::vector<int> inliers;
    bool solved = false;
    try {
        solved = cv::solvePnPRansac(obj, img, Kc, cv::noArray(), rvec, tvec, false,
                                    params.ransac_iterations, float(params.reprojection_error),
                                    params.ransac_confidence, inliers, cv::SOLVEPNP_SQPNP);
    } catch (const cv::Exception& e) {
        res.reason = std::string("RANSAC failed: ") + e.what();
        return res;
    }
    if (!solved || inliers.empty()) {
        res.reason = "RANSAC failed";
        return res;
    }
    res.inliers = int(inliers.size());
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
