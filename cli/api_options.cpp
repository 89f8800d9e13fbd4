#include "cli/api_options.hpp"

#include <algorithm>
#include <cstring>

#include "cli/common.hpp"
#include "cli/pose_options.hpp"
#include "core/error.hpp"

namespace nemo::cli {

api::PoseParams api_pose_params(const Args& a, const api::ModelInfo& model) {
    const geometry::PoseParams g = pose_params(a, model.conf_mode, model.conf_min, model.conf_max);
    api::PoseParams p;
    p.conf_threshold = g.conf_threshold;
    p.min_points = g.min_points;
    p.ransac_iterations = g.ransac_iterations;
    p.reprojection_error = g.reprojection_error;
    p.ransac_confidence = g.ransac_confidence;
    p.min_inlier_ratio = g.min_inlier_ratio;
    p.nemo_scale = g.nemo_scale;
    return p;
}

api::DetectParams api_detect_params(const Args& a) {
    const geometry::DetectParams g = detect_params(a);
    NEMO_CHECK(g.window_divisors.size() <= NEMO_MAX_WINDOW_DIVISORS, "--window-divisors: at most ",
               NEMO_MAX_WINDOW_DIVISORS, " divisors");
    api::DetectParams p;
    p.num_window_divisors = int(g.window_divisors.size());
    std::copy(g.window_divisors.begin(), g.window_divisors.end(), p.window_divisors);
    p.stride_divisor = g.stride_divisor;
    p.batch_size = g.batch_size;
    p.mask_threshold = g.mask_threshold;
    p.min_area = g.min_area;
    p.drop_border = g.drop_border;
    return p;
}

nlohmann::json pose_json(const api::Pose& p) {
    geometry::PoseResult r;
    r.ok = p.ok != 0;
    std::copy(p.T, p.T + 16, r.T.begin());
    r.inlier_ratio = p.inlier_ratio;
    r.valid_points = p.valid_points;
    r.inliers = p.inliers;
    r.reason = p.reason;
    return pose_json(r);
}

void nemo_bounds(const api::Nemo& nemo, double scale, std::array<double, 3>& lo, std::array<double, 3>& hi) {
    NemoObject points;
    points.surface_points = tensor_of(nemo.tensor(NEMO_SURFACE_POINTS));
    nemo_bounds(points, scale, lo, hi);
}

}  // namespace nemo::cli
