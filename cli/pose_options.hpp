#pragma once
// The PnP options the pose-estimating commands share (pose, detect, reconstruct, track).
#include <string>
#include <vector>

#include "cli/args.hpp"
#include "geometry/pose.hpp"

namespace nemo::cli {

// --conf-threshold, --min-points, --ransac-iterations, --reprojection-error,
// --min-inlier-ratio, --nemo-scale.
std::vector<OptionSpec> pose_options();
// a followed by b.
std::vector<OptionSpec> concat(std::vector<OptionSpec> a, const std::vector<OptionSpec>& b);
// The options' values; the default conf threshold follows the model's conf mode.
geometry::PoseParams pose_params(const Args& a, const std::string& conf_mode, double vmin,
                                 double vmax);

}  // namespace nemo::cli
