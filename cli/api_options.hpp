#pragma once
// The command line's pose and detection options, boxes, intrinsics and pose JSON in the
// public API's types (nemo/nemo.hpp), for commands that are clients of the API.
#include <array>
#include <nemo/nemo.hpp>
#include <nlohmann/json.hpp>

#include "cli/args.hpp"
#include "geometry/pose.hpp"

namespace nemo::cli {

// pose_params() (cli/pose_options.hpp) for the model's confidence mode.
api::PoseParams api_pose_params(const Args& a, const api::ModelInfo& model);
// detect_params() (cli/pose_options.hpp).
api::DetectParams api_detect_params(const Args& a);
// pose_json() (cli/common.hpp) of an API pose.
nlohmann::json pose_json(const api::Pose& p);
// nemo_bounds() (cli/common.hpp) of an API NeMO.
void nemo_bounds(const api::Nemo& nemo, double scale, std::array<double, 3>& lo, std::array<double, 3>& hi);

inline api::Box api_box(const geometry::Box& b) { return {b.x0, b.y0, b.x1, b.y1}; }
inline geometry::Box box_of(const api::Box& b) { return {b.x0, b.y0, b.x1, b.y1}; }
inline geometry::Intrinsics intrinsics_of(const api::Intrinsics& K) { return {K.fx, K.fy, K.cx, K.cy}; }
inline api::Intrinsics api_intrinsics(const geometry::Intrinsics& K) { return {K.fx, K.fy, K.cx, K.cy}; }

}  // namespace nemo::cli
