#include "cli/pose_options.hpp"

#include <cstdio>
#include <sstream>
#include <variant>

#include "cli/option_values.hpp"
#include "core/error.hpp"

namespace nemo::cli {

namespace {

// One numeric option of an API struct: name, metavariable, help (its default is appended
// from the struct's *_init) and the field it sets.
template <class S>
struct Field {
    const char* name;
    const char* value;
    const char* help;
    std::variant<int S::*, double S::*> member;
};

std::string number(double v) {
    char b[32];
    std::snprintf(b, sizeof b, "%g", v);
    return b;
}

template <class S>
OptionSpec spec(const Field<S>& f, const S& defaults) {
    const std::string d = std::visit([&](auto m) { return number(double(defaults.*m)); }, f.member);
    return {f.name, f.value, std::string(f.help) + " (default " + d + ")"};
}

template <class S>
void apply(const Field<S>& f, const Args& a, S& s) {
    std::visit(
        [&](auto m) {
            if constexpr (std::is_same_v<decltype(m), int S::*>) s.*m = a.get_int(f.name, s.*m);
            else s.*m = a.get_double(f.name, s.*m);
        },
        f.member);
}

const Field<nemo_pose_params> kPoseFields[] = {
    {"min-points", "N", "confident pixels needed", &nemo_pose_params::min_points},
    {"ransac-iterations", "N", "RANSAC iterations", &nemo_pose_params::ransac_iterations},
    {"reprojection-error", "PX", "RANSAC inlier threshold in pixels", &nemo_pose_params::reprojection_error},
    {"min-inlier-ratio", "R", "reject poses with fewer inliers", &nemo_pose_params::min_inlier_ratio},
    {"nemo-scale", "S", "NeMO units -> metric units of the result", &nemo_pose_params::nemo_scale},
};

const Field<nemo_detect_params> kDetectFields[] = {
    {"stride-divisor", "N", "stride = side / N", &nemo_detect_params::stride_divisor},
    {"batch", "N", "windows decoded per batch", &nemo_detect_params::batch_size},
    {"min-area", "PX", "drop smaller components", &nemo_detect_params::min_area},
};

const Field<nemo_pose_box_params> kCropFields[] = {
    {"crop-margin", "M",
     "a NeMO posed on the last frame is cut along its points' box at that pose, grown by M times its longer "
     "side on each side",
     &nemo_pose_box_params::margin},
};

// The depth unit of 16-bit PNGs as RGB-D cameras (RealSense, Kinect) write them: mm.
constexpr double kDepthScale = 0.001;

}  // namespace

std::vector<OptionSpec> pose_options() {
    const api::PoseParams d;
    std::vector<OptionSpec> v = {
        {"conf-threshold", "X", "keep pixels with conf > X (default: 1.2 for the tanh,1,2 conf mode as in the "
                                "published demo, else " + number(d.conf_threshold) + " as in the paper)"}};
    for (const auto& f : kPoseFields) v.push_back(spec(f, static_cast<const nemo_pose_params&>(d)));
    return v;
}

std::vector<OptionSpec> concat(std::vector<OptionSpec> a, const std::vector<OptionSpec>& b) {
    a.insert(a.end(), b.begin(), b.end());
    return a;
}

api::PoseParams pose_params(const Args& a, api::PoseParams p) {
    p.conf_threshold = a.get_double("conf-threshold", p.conf_threshold);
    for (const auto& f : kPoseFields) apply(f, a, static_cast<nemo_pose_params&>(p));
    NEMO_CHECK(p.min_points >= 6 && p.ransac_iterations >= 1 && p.reprojection_error > 0 &&
                   p.min_inlier_ratio >= 0 && p.min_inlier_ratio <= 1 && p.nemo_scale > 0,
               "pose parameters out of range (min-points >= 6, iterations >= 1, reprojection "
               "error > 0, 0 <= inlier ratio <= 1, nemo scale > 0)");
    return p;
}

std::vector<OptionSpec> detect_options() {
    const api::DetectParams d;
    std::string divisors;
    for (int i = 0; i < d.num_window_divisors; ++i) {
        if (i) divisors += ",";
        divisors += std::to_string(d.window_divisors[i]);
    }
    std::vector<OptionSpec> v = {
        {"window-divisors", "D1,D2,..", "window sides min(H,W)/D (default " + divisors + " as the paper)"}};
    for (const auto& f : kDetectFields) v.push_back(spec(f, static_cast<const nemo_detect_params&>(d)));
    v.push_back({"keep-border", "", "keep components that touch the image border"});
    return v;
}

api::DetectParams detect_params(const Args& a) {
    api::DetectParams p;
    if (auto d = a.get("window-divisors")) {
        std::vector<int> divisors;
        std::stringstream ss(*d);
        std::string item;
        while (std::getline(ss, item, ',')) divisors.push_back(parse_int(item, "--window-divisors"));
        for (int v : divisors) NEMO_CHECK(v >= 1, "--window-divisors must be positive integers, got '", *d, "'");
        NEMO_CHECK(!divisors.empty(), "--window-divisors is empty");
        NEMO_CHECK(divisors.size() <= NEMO_MAX_WINDOW_DIVISORS, "--window-divisors: at most ",
                   NEMO_MAX_WINDOW_DIVISORS, " divisors");
        p.num_window_divisors = int(divisors.size());
        std::copy(divisors.begin(), divisors.end(), p.window_divisors);
    }
    for (const auto& f : kDetectFields) apply(f, a, static_cast<nemo_detect_params&>(p));
    p.drop_border = !a.flag("keep-border");
    NEMO_CHECK(p.stride_divisor >= 1 && p.batch_size >= 1 && p.min_area >= 0,
               "--stride-divisor and --batch must be >= 1, --min-area >= 0");
    return p;
}

std::vector<OptionSpec> crop_options() {
    const api::PoseBoxParams d;
    std::vector<OptionSpec> v;
    for (const auto& f : kCropFields) v.push_back(spec(f, static_cast<const nemo_pose_box_params&>(d)));
    return v;
}

api::PoseBoxParams crop_params(const Args& a) {
    api::PoseBoxParams p;
    for (const auto& f : kCropFields) apply(f, a, static_cast<nemo_pose_box_params&>(p));
    NEMO_CHECK(p.margin >= 0, "--crop-margin must be >= 0");
    return p;
}

std::vector<OptionSpec> depth_options(const std::string& depth_value, const std::string& depth_help) {
    return {
        {"depth", depth_value, depth_help},
        {"depth-scale", "S", "metres per depth unit (default " + number(kDepthScale) + ")"},
        {"icp-source", "nemo|pointmap", "ICP source: the NeMO's surface points (default with "
                                        "--nemo) or the confident pointmap pixels"},
        {"icp-rigid", "", "rigid ICP instead of a similarity (when --nemo-scale is metric)"},
    };
}

double depth_scale(const Args& a) { return a.get_double("depth-scale", kDepthScale); }

std::optional<api::IcpParams> icp_params(const Args& a, bool have_nemo) {
    if (!a.get("depth")) {
        NEMO_CHECK(!a.get("depth-scale") && !a.get("icp-source") && !a.flag("icp-rigid"),
                   "--depth-scale, --icp-source and --icp-rigid need --depth");
        return std::nullopt;
    }
    api::IcpParams p;
    const std::string src = a.get("icp-source").value_or(have_nemo ? "nemo" : "pointmap");
    NEMO_CHECK(src == "nemo" || src == "pointmap", "--icp-source must be nemo or pointmap, got '", src, "'");
    NEMO_CHECK(src == "pointmap" || have_nemo,
               "--icp-source nemo needs the NeMO's points: with --outputs use --icp-source pointmap");
    p.source = src == "nemo" ? NEMO_ICP_SOURCE_NEMO : NEMO_ICP_SOURCE_POINTMAP;
    p.estimate_scale = !a.flag("icp-rigid");
    return p;
}

}  // namespace nemo::cli
