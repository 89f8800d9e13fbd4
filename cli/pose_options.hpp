#pragma once
// The PnP, detection and ICP options the commands share (pose, detect, reconstruct, bop,
// track). Each option is one entry: its name, help, the API struct field it sets, and the
// default --help prints, read from the struct's *_init.
#include <nemo/nemo.hpp>
#include <optional>
#include <string>
#include <vector>

#include "cli/args.hpp"

namespace nemo::cli {

// --conf-threshold, --min-points, --ransac-iterations, --reprojection-error,
// --min-inlier-ratio, --nemo-scale.
std::vector<OptionSpec> pose_options();
// a followed by b.
std::vector<OptionSpec> concat(std::vector<OptionSpec> a, const std::vector<OptionSpec>& b);
// The options' values over `defaults` (the model's or the outputs' pose_params()).
api::PoseParams pose_params(const Args& a, api::PoseParams defaults);
// --window-divisors, --stride-divisor, --batch, --min-area, --keep-border and their values.
std::vector<OptionSpec> detect_options();
api::DetectParams detect_params(const Args& a);

// --crop-margin: nemo track's crops from the last pose (api::pose_box).
std::vector<OptionSpec> crop_options();
api::PoseBoxParams crop_params(const Args& a);

// --depth and its companions (`depth_help` says what --depth takes): the ICP refinement
// of nemo pose --depth and nemo track --depth.
std::vector<OptionSpec> depth_options(const std::string& depth_value, const std::string& depth_help);
// --depth-scale, or its default (metres per depth unit).
double depth_scale(const Args& a);
// --icp-source and --icp-rigid over the API's ICP defaults; have_nemo: the NeMO's points
// are at hand (the default source then). Throws when a companion is given without --depth.
std::optional<api::IcpParams> icp_params(const Args& a, bool have_nemo);

}  // namespace nemo::cli
