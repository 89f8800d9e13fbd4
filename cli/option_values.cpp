#include "cli/option_values.hpp"

#include <algorithm>
#include <cmath>
#include <glob.h>

#include "cli/args.hpp"
#include "core/error.hpp"
#include "nets/nemo_object.hpp"

namespace nemo::cli {

geometry::Intrinsics intrinsics_value(const std::string& text, const std::string& command) {
    const std::vector<double> v = parse_list(text, 4, command, "intrinsics");
    NEMO_CHECK(v[0] > 0 && v[1] > 0, "--intrinsics: focal lengths must be positive, got fx=",
               v[0], " fy=", v[1]);
    return {v[0], v[1], v[2], v[3]};
}

geometry::Box box_value(const std::string& text, const std::string& command, const std::string& name) {
    const std::vector<double> v = parse_list(text, 4, command, name);
    const geometry::Box b{v[0], v[1], v[2], v[3]};
    NEMO_CHECK(b.width() > 0 && b.height() > 0, "--", name, ": x1 > x0 and y1 > y0 needed, got ",
               v[0], ",", v[1], ",", v[2], ",", v[3]);
    NEMO_CHECK(std::abs(b.width() - b.height()) <= 1e-6 * b.width(), "--", name,
               ": the box must be square, got ", b.width(), " x ", b.height());
    return b;
}

AnchorPose anchor_pose_value(const std::string& text, const std::string& command) {
    const std::vector<double> v = parse_list(text, 12, command, "anchor-pose");
    AnchorPose p;
    std::copy(v.begin(), v.begin() + 9, p.R.begin());
    std::copy(v.begin() + 9, v.end(), p.t.begin());
    nets::check_rotation(p.R, "--anchor-pose: R");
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
