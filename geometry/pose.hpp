#pragma once
// 6DoF pose from one decoded crop (reference-model.md section 8).
//
// The decoder predicts, for every pixel of an S x S query crop, the NeMO-space 3D point
// seen there (`pts3d`) and a confidence (`conf`). The crop was cut from the camera image
// along a square box and resized to S x S, which is the same as scaling the whole image by
// s = S / side and cutting at (x0*s, y0*s): so crop pixel (u, v) is the image point
// (u + x0*s, v + y0*s) of a camera with intrinsics s*K. PnP on those correspondences gives
// the object-to-camera transform. Geometry never touches the networks: it works on the
// decoded maps as tensors, channels last.
#include <array>
#include <string>

#include "core/tensor.hpp"

namespace nemo::geometry {

using Pose4 = std::array<double, 16>;  // row-major 4x4 rigid transform

// Pinhole intrinsics in pixels (no skew, no distortion).
struct Intrinsics {
    double fx = 0, fy = 0, cx = 0, cy = 0;
};

// Axis-aligned box in image pixels, [x0, x1) x [y0, y1).
struct Box {
    double x0 = 0, y0 = 0, x1 = 0, y1 = 0;
    double width() const { return x1 - x0; }
    double height() const { return y1 - y0; }
};

// The decoder's maps for one S x S crop, as the engine's decoder outputs them.
struct DecodedMaps {
    Tensor pts3d;      // [S, S, 3] NeMO coordinates
    Tensor conf;       // [S, S]
    Tensor mask;       // [S, S] modal mask probability
    Tensor mask_full;  // [S, S] amodal mask probability
};

struct PoseParams {
    // Keep pixels with conf > conf_threshold (compared in float, like the reference). The paper uses 0.1 on its confidence scale;
    // the published demo code uses 1.2 with dpt_conf_mode "tanh,1,2" (conf in [1, 2]).
    // The right value depends on the checkpoint's conf mode: pass it explicitly.
    double conf_threshold = 0.1;
    int min_points = 256;              // the reference needs 16 * 16 confident pixels
    int ransac_iterations = 500;       // paper; the most hypotheses RANSAC draws
    double reprojection_error = 6.0;   // paper, pixels of the scaled crop camera
    double ransac_confidence = 0.99999;  // the reference code's solvePnPRansac confidence
    double min_inlier_ratio = 0.3;     // paper: inliers / confident pixels
    double nemo_scale = 1.0;           // 3D points are pts3d * nemo_scale
    // Each hypothesis is scored on at most this many of the confident points (a fixed
    // random subset); the best one's inliers are then counted on all of them.
    int max_scored_points = 2000;
};

// The conf threshold for a checkpoint's confidence mode: 1.2 for "tanh" in [1, 2] (the
// published demo), else 0.1 (the paper).
inline double default_conf_threshold(const std::string& conf_mode, double vmin, double vmax) {
    return conf_mode == "tanh" && vmin == 1.0 && vmax == 2.0 ? 1.2 : 0.1;
}

struct PoseResult {
    bool ok = false;
    // Object-to-camera transform, row-major 4x4; identity unless ok.
    Pose4 T{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    double inlier_ratio = 0;  // inliers / valid_points (0 if RANSAC did not run or failed)
    int valid_points = 0;     // pixels with conf > threshold
    int inliers = 0;
    std::string reason;  // why not ok; empty when ok
    // The work RANSAC did: hypotheses drawn and points projected (all of them together).
    int hypotheses = 0;
    int64_t projections = 0;
};

// The crop-to-image mapping of section 8 for a square box and crop side S.
struct CropMapping {
    double scale = 1;            // s = S / side
    double u_offset = 0;         // crop pixel u -> u + u_offset (= x0 * s)
    double v_offset = 0;         // crop pixel v -> v + v_offset (= y0 * s)
    Intrinsics K;                // s * K (K'[2][2] stays 1)
};

// Throws nemo::Error if the box is not square (|w - h| > 1e-6 * w), has a non-positive or
// non-finite side, or S < 1: a non-square box is a caller bug, not a data outcome.
CropMapping crop_mapping(const Box& box, int S, const Intrinsics& K);

// PnP on the confident pixels of one decoded crop: RANSAC over minimal 4-point AP3P
// hypotheses, then SQPnP (OpenCV, no distortion) on the best hypothesis's inliers, as
// OpenCV's solvePnPRansac(SOLVEPNP_SQPNP) does, with a bounded cost (pose.cpp). pts3d [S,S,3], conf [S,S]; box is the square crop box in the camera image.
// Throws nemo::Error on wrong shapes, a non-square box or bad intrinsics/params (caller
// bugs). Returns ok=false with a distinct reason for data outcomes: non-finite values in
// the maps, too few confident points, RANSAC failure, inlier ratio below the minimum.
// Never returns a pose computed from fewer than params.min_points points.
PoseResult estimate_pose(const Tensor& pts3d, const Tensor& conf, const Box& box,
                         const Intrinsics& K, const PoseParams& params = {});

// Inverse of a rigid transform [R t; 0 1].
Pose4 invert_rigid(const Pose4& T);

}  // namespace nemo::geometry
