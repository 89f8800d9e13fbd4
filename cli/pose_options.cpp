#include "cli/pose_options.hpp"

#include <sstream>

#include "cli/option_values.hpp"
#include "core/error.hpp"

namespace nemo::cli {

std::vector<OptionSpec> pose_options() {
    return {
        {"conf-threshold", "X", "keep pixels with conf > X (default: 1.2 for the tanh,1,2 conf "
                                "mode as in the published demo, else 0.1 as in the paper)"},
        {"min-points", "N", "confident pixels needed (default 256)"},
        {"ransac-iterations", "N", "RANSAC iterations (default 500)"},
        {"reprojection-error", "PX", "RANSAC inlier threshold in pixels (default 6)"},
        {"min-inlier-ratio", "R", "reject poses with fewer inliers (default 0.3)"},
        {"nemo-scale", "S", "NeMO units -> metric units of the result (default 1)"},
    };
}

std::vector<OptionSpec> concat(std::vector<OptionSpec> a, const std::vector<OptionSpec>& b) {
    a.insert(a.end(), b.begin(), b.end());
    return a;
}

api::PoseParams pose_params(const Args& a, api::PoseParams p) {
    p.conf_threshold = a.get_double("conf-threshold", p.conf_threshold);
    p.min_points = a.get_int("min-points", p.min_points);
    p.ransac_iterations = a.get_int("ransac-iterations", p.ransac_iterations);
    p.reprojection_error = a.get_double("reprojection-error", p.reprojection_error);
    p.min_inlier_ratio = a.get_double("min-inlier-ratio", p.min_inlier_ratio);
    p.nemo_scale = a.get_double("nemo-scale", p.nemo_scale);
    NEMO_CHECK(p.min_points >= 6 && p.ransac_iterations >= 1 && p.reprojection_error > 0 &&
                   p.min_inlier_ratio >= 0 && p.min_inlier_ratio <= 1 && p.nemo_scale > 0,
               "pose parameters out of range (min-points >= 6, iterations >= 1, reprojection "
               "error > 0, 0 <= inlier ratio <= 1, nemo scale > 0)");
    return p;
}

geometry::PoseParams pose_params(const Args& a, const std::string& conf_mode, double vmin,
                                 double vmax) {
    api::PoseParams d;
    d.conf_threshold = geometry::default_conf_threshold(conf_mode, vmin, vmax);
    const api::PoseParams p = pose_params(a, d);
    geometry::PoseParams g;
    g.conf_threshold = p.conf_threshold;
    g.min_points = p.min_points;
    g.ransac_iterations = p.ransac_iterations;
    g.reprojection_error = p.reprojection_error;
    g.ransac_confidence = p.ransac_confidence;
    g.min_inlier_ratio = p.min_inlier_ratio;
    g.nemo_scale = p.nemo_scale;
    return g;
}

std::vector<OptionSpec> detect_options() {
    return {
        {"window-divisors", "D1,D2,..", "window sides min(H,W)/D (default 1,2 as the paper)"},
        {"stride-divisor", "N", "stride = side / N (default 3)"},
        {"batch", "N", "windows decoded per batch (default 8)"},
        {"min-area", "PX", "drop smaller components (default 1024)"},
        {"keep-border", "", "keep components that touch the image border"},
    };
}

geometry::DetectParams detect_params(const Args& a) {
    geometry::DetectParams dp;
    if (auto d = a.get("window-divisors")) {
        dp.window_divisors.clear();
        std::stringstream ss(*d);
        std::string item;
        while (std::getline(ss, item, ','))
            dp.window_divisors.push_back(parse_int(item, "--window-divisors"));
        for (int v : dp.window_divisors)
            NEMO_CHECK(v >= 1, "--window-divisors must be positive integers, got '", *d, "'");
        NEMO_CHECK(!dp.window_divisors.empty(), "--window-divisors is empty");
    }
    dp.stride_divisor = a.get_int("stride-divisor", dp.stride_divisor);
    dp.batch_size = a.get_int("batch", dp.batch_size);
    dp.min_area = a.get_int("min-area", dp.min_area);
    dp.drop_border = !a.flag("keep-border");
    NEMO_CHECK(dp.stride_divisor >= 1 && dp.batch_size >= 1 && dp.min_area >= 0,
               "--stride-divisor and --batch must be >= 1, --min-area >= 0");
    return dp;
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

}  // namespace nemo::cli
