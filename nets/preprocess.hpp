#pragma once
// Image preprocessing shared by encoder and decoder (reference-model.md section 2): the
// official loaders' 8-bit inputs from files, frames and boxes; then the model's own
// transform, torchvision Resize(S, BICUBIC, antialias=True) -> CenterCrop(S) -> Normalize,
// on a float RGB image. Images are channels last: [h, w, 3], values in [0, 1] (8-bit images:
// nemo::image_to_tensor in core/image.hpp, v / 255 as torchvision's ToTensor).
#include <array>
#include <cstdint>
#include <span>
#include <utility>

#include "core/image.hpp"
#include "core/tensor.hpp"

namespace nemo {

// The model's 8-bit side x side input as the official loaders make it from a decoded
// image (reference-model.md section 2, nemolib.utils), one function per source, each
// ending in Pillow's Image.resize(BICUBIC) (kernels::resize_bicubic_pil). Feed
// image_to_tensor() of the result to the model: its own transform passes S x S unchanged.
// An image file (load_image): the whole image, stretched to side x side.
RgbImage file_input(const RgbImage& image, int64_t side);
// A camera or video frame: the centre square (center_crop: offsets (h - s) // 2), resized.
RgbImage frame_input(const RgbImage& frame, int64_t side);
// The square box_side x box_side at (x0, y0) of the full image (black where it leaves the
// image), resized: a --box crop.
RgbImage box_input(const RgbImage& image, int64_t x0, int64_t y0, int64_t box_side, int64_t side);
// Pillow's Image.resize((width, height), BICUBIC).
RgbImage resize_pil(const RgbImage& image, int64_t width, int64_t height);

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
