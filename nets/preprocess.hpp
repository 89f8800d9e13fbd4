#pragma once
// Image preprocessing shared by encoder and decoder (reference-model.md section 2):
// torchvision Resize(S, BICUBIC, antialias=True) -> CenterCrop(S) -> Normalize, on a
// float RGB image. Images are channels last: [h, w, 3], values in [0, 1] (8-bit images:
// nemo::image_to_tensor in core/image.hpp, v / 255 as torchvision's ToTensor).
#include <array>
#include <cstdint>
#include <span>
#include <utility>

#include "core/tensor.hpp"

namespace nemo {

// Size after the resize: shorter side -> side, longer -> floor(side * long / short).
std::pair<int64_t, int64_t> resized_size(int64_t h, int64_t w, int64_t side);

// Offset of a centred crop of `side` inside `n` >= side: round((n - side) / 2) with
// Python's rounding (halves to even), as torchvision's CenterCrop.
int64_t center_crop_offset(int64_t n, int64_t side);

// The square, in the h x w image's pixels, that resize + center crop keep: {x0, y0, x1, y1}.
std::array<double, 4> center_crop_square(int64_t h, int64_t w, int64_t side);

// Resize + center crop, not normalized: [h, w, 3] -> [side, side, 3] in [0, 1] (the crop
// the model sees, e.g. for pictures).
Tensor resize_and_crop(const Tensor& rgb, int64_t side);

// One image [h, w, 3] in [0, 1] -> normalized [side, side, 3].
Tensor preprocess_image(const Tensor& rgb, int64_t side);

// Several images of any sizes -> [t, side, side, 3].
Tensor preprocess_images(std::span<const Tensor> rgb, int64_t side);

}  // namespace nemo
