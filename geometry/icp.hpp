#pragma once
// Pose refinement with a depth image: robust point-to-plane ICP between object points under
// the current pose and the depth pixels of the object, back-projected.
//
// Data association is projective (each source point takes the depth pixel it projects to),
// which is what a PnP pose needs: its reprojection is already right, its error is mostly
// along the viewing rays (distance and scale), and that is exactly what depth measures.
//
// Similarity, not rigid, by default: the NeMO frame's unit is fixed by the anchor template
// (its visible points span 1/3 of [-1,1]^3), not by metres, so PnP on NeMO coordinates
// times a guessed --nemo-scale puts the object at a distance off by the scale's error
// (10 % too large coordinates give a pose 10 % too far). A rigid fit would keep that wrong
// size and pay for it with a wrong translation; a similarity fit recovers the size from the
// depth (reported as `scale`: metric object points = scale * source points). With a known
// metric size (a NeMO with "mesh_to_nemo" from a CAD model) the rigid fit is the right one
// and `estimate_scale = false` gives it.
#include <string>

#include "core/tensor.hpp"
#include "geometry/pose.hpp"

namespace nemo::geometry {

struct IcpParams {
    bool estimate_scale = true;     // similarity (7 DoF) or rigid (6 DoF)
    int max_iterations = 30;
    int min_correspondences = 30;   // fewer source points that meet depth: no refinement
    double min_inlier_fraction = 0.3;  // inliers / correspondences at the end
    double max_scale_change = 1.5;  // the fitted scale must lie in [1/x, x]
    int normal_radius = 2;          // depth normals from a (2r+1)^2 window (PCA)
};

struct IcpResult {
    bool ok = false;
    Pose4 T{};            // refined rigid object-to-camera; the initial pose unless ok
    double scale = 1;     // metric object points = scale * source points (1 when rigid)
    int target_points = 0;     // depth pixels in the mask with a surface normal
    int correspondences = 0;   // source points that project onto such a pixel (last step)
    int inliers = 0;           // correspondences within the robust cut-off
    double inlier_rmse = 0;    // point-to-plane RMS over the inliers, depth units (metres)
    int iterations = 0;
    std::string reason;  // why not ok: depth missing/empty, too few correspondences, inconsistent
};

// source: [n, 3] object points in the units of `initial` (e.g. NeMO coordinates times
// nemo_scale); `visible_only`: the source also holds points the camera cannot see (a NeMO's
// back side), so only the front-most points per image cell take part. depth: [H, W] metres,
// 0 or non-finite = no measurement. mask: [H, W], > 0.5 where the pixels are the object's.
// Throws nemo::Error on wrong shapes or parameters; data problems give ok = false.
IcpResult refine_pose_icp(const Tensor& source, bool visible_only, const Pose4& initial,
                          const Tensor& depth, const Tensor& mask, const Intrinsics& K,
                          const IcpParams& params = {});

// Where ICP takes its source points from (nemo pose --icp-source).
enum class IcpSource { nemo, pointmap };

// One PnP pose of a decoded crop refined with depth: target = the depth pixels inside the
// crop's modal mask; source = the NeMO's surface points (`nemo_points`, [n, 3]) or the
// crop's confident pointmap pixels, times pose.nemo_scale, as for PnP. Not ok without a PnP pose.
IcpResult refine_crop_pose(const PoseResult& pnp, const DecodedMaps& maps, const Box& box,
                           const Intrinsics& K, const Tensor& depth, IcpSource source,
                           const Tensor& nemo_points, const PoseParams& pose,
                           const IcpParams& params = {});

// A crop's [S, S] mask placed back into an [height, width] image along its square box
// (nearest crop pixel per image pixel), 0 outside the box.
Tensor crop_mask_to_image(const Tensor& crop_mask, const Box& box, int height, int width);

// ICP source points from a decoded crop: per pixel with conf > threshold, the component-wise
// median of pts3d over the confident pixels of its 3x3 neighbourhood (at least 5), times
// `scale`, [m, 3]. Why the median: noise in the source acts as noise in the regressor of
// the fit and shrinks the fitted scale (2 mm of pointmap noise on a 10 cm object: 2 %);
// the median cuts the noise, and single wild pixels, several-fold.
Tensor pointmap_source(const Tensor& pts3d, const Tensor& conf, double threshold, double scale);

}  // namespace nemo::geometry
