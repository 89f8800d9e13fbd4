#pragma once
// The PnP and detection options the commands share (pose, detect, reconstruct, bop, track).
#include <nemo/nemo.hpp>
#include <string>
#include <vector>

#include "cli/args.hpp"
#include "geometry/detect.hpp"
#include "geometry/pose.hpp"

namespace nemo::cli {

// --conf-threshold, --min-points, --ransac-iterations, --reprojection-error,
// --min-inlier-ratio, --nemo-scale.
std::vector<OptionSpec> pose_options();
// a followed by b.
std::vector<OptionSpec> concat(std::vector<OptionSpec> a, const std::vector<OptionSpec>& b);
// The options' values over `defaults` (the model's or the outputs' pose_params()).
api::PoseParams pose_params(const Args& a, api::PoseParams defaults);
// The same for geometry/; the default conf threshold follows the model's conf mode.
geometry::PoseParams pose_params(const Args& a, const std::string& conf_mode, double vmin,
                                 double vmax);
// --window-divisors, --stride-divisor, --batch, --min-area, --keep-border and their values.
std::vector<OptionSpec> detect_options();
api::DetectParams api_detect_params(const Args& a);
geometry::DetectParams detect_params(const Args& a);

}  // namespace nemo::cli
