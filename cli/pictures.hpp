#pragma once
// Pictures of the engine's outputs, for people rather than programs: masks over the
// image, confidence as a colour map, the pointmap as RGB, detection boxes, pose axes and
// the NeMO's 3D box. All take channels-last tensors and return 8-bit RGB images.
#include <array>
#include <nemo/nemo.hpp>
#include <string>
#include <vector>

#include "core/image.hpp"
#include "core/tensor.hpp"

namespace nemo::cli {

// [H,W,3] float in [0,1] -> 8-bit RGB.
RgbImage to_rgb8(const Tensor& image);
// Blends a red (amodal) and green (modal) tint over `image` where the masks exceed 0.5.
RgbImage mask_overlay(const Tensor& image, const Tensor& mask, const Tensor& mask_full);
// [H,W] scalar map -> colour map (blue = low, yellow = high), range from the data.
RgbImage colour_map(const Tensor& map);
// [H,W,3] NeMO coordinates -> RGB, each axis normalised by the map's extent.
RgbImage pointmap_rgb(const Tensor& pts3d, const Tensor& conf);
// Draws boxes with their score as text.
void draw_boxes(RgbImage& img, const std::vector<api::Box>& boxes,
                const std::vector<double>& scores);
// Draws one box in `colour` (RGB) with `label` above it.
void draw_box(RgbImage& img, const api::Box& box, const std::string& label,
              const std::array<uint8_t, 3>& colour);
// Tints `img` with `colour` where an S x S crop mask decoded from the square `box` exceeds
// 0.5 (the mask stretched over the box, nearest; outside the image is skipped).
void tint_mask(RgbImage& img, const Tensor& mask, const api::Box& box,
               const std::array<uint8_t, 3>& colour);
// Draws the object frame's axes (x red, y green, z blue, `axis_length` long) and the
// 3D box [lo, hi] of the NeMO points projected with K and the object-to-camera T.
void draw_pose(RgbImage& img, const double (&T)[16], const api::Intrinsics& K,
               double axis_length, const std::array<double, 3>& lo,
               const std::array<double, 3>& hi);
void save_png(const std::string& path, const RgbImage& img);

}  // namespace nemo::cli
