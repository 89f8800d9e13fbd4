#pragma once
// The values users type into options, parsed from the string alone (no Args, no files
// but what a frame pattern names), so tests/fuzz/fuzz_options.cpp runs them on any text.
// `command` is the subcommand the option belongs to, for the messages.
#include <array>
#include <nemo/nemo.hpp>
#include <string>
#include <vector>

namespace nemo::cli {

// --intrinsics "fx,fy,cx,cy": finite numbers, positive focal lengths.
api::Intrinsics intrinsics_value(const std::string& text, const std::string& command);
// --box (or `name`) "x0,y0,x1,y1": a square with a positive side.
api::Box box_value(const std::string& text, const std::string& command, const std::string& name);

// --anchor-pose "R11,..,R33,T1,T2,T3": a rotation (row-major) and a translation.
struct AnchorPose {
    std::array<double, 9> R;
    std::array<double, 3> t;
};
AnchorPose anchor_pose_value(const std::string& text, const std::string& command);

// A frame source that is a glob pattern (holds *, ? or [) rather than a file or folder.
bool is_glob_pattern(const std::string& spec);
// The paths a glob pattern matches, in name order; throws when it cannot be expanded.
std::vector<std::string> glob_files(const std::string& pattern);

}  // namespace nemo::cli
