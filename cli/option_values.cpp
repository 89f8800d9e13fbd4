#include "cli/option_values.hpp"

#include <algorithm>
#include <cmath>
#include <glob.h>

#include "cli/args.hpp"
#include "core/error.hpp"

namespace nemo::cli {

api::Intrinsics intrinsics_value(const std::string& text, const std::string& command) {
    const std::vector<double> v = parse_list(text, 4, command, "intrinsics");
    NEMO_CHECK(v[0] > 0 && v[1] > 0, "--intrinsics: focal lengths must be positive, got fx=",
               v[0], " fy=", v[1]);
    return {v[0], v[1], v[2], v[3]};
}

api::Box box_value(const std::string& text, const std::string& command, const std::string& name) {
    const std::vector<double> v = parse_list(text, 4, command, name);
    const double width = v[2] - v[0], height = v[3] - v[1];
    NEMO_CHECK(width > 0 && height > 0, "--", name, ": x1 > x0 and y1 > y0 needed, got ", v[0], ",", v[1], ",",
               v[2], ",", v[3]);
    NEMO_CHECK(std::abs(width - height) <= 1e-6 * width, "--", name, ": the box must be square, got ", width,
               " x ", height);
    return {v[0], v[1], v[2], v[3]};
}

AnchorPose anchor_pose_value(const std::string& text, const std::string& command) {
    const std::vector<double> v = parse_list(text, 12, command, "anchor-pose");
    AnchorPose p;
    std::copy(v.begin(), v.begin() + 9, p.R.begin());
    std::copy(v.begin() + 9, v.end(), p.t.begin());
    api::check_rotation(p.R, "--anchor-pose: R");
    return p;
}

bool is_glob_pattern(const std::string& spec) { return spec.find_first_of("*?[") != std::string::npos; }

std::vector<std::string> glob_files(const std::string& pattern) {
    glob_t g{};
    const int rc = ::glob(pattern.c_str(), 0, nullptr, &g);
    std::vector<std::string> out;
    if (rc == 0)
        for (size_t i = 0; i < g.gl_pathc; ++i) out.push_back(g.gl_pathv[i]);
    globfree(&g);
    NEMO_CHECK(rc == 0 || rc == GLOB_NOMATCH, pattern, ": cannot expand the pattern");
    std::sort(out.begin(), out.end());
    return out;
}

}  // namespace nemo::cli
