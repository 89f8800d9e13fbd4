#pragma once
// Resampling on [h, w, c] float images/maps (channels last; loop over a batch outside).
#include <cstdint>

#include "kernels/types.hpp"

namespace nemo::kernels {

// torch interpolate(scale_factor=2, mode="bilinear", align_corners=True): [2h, 2w, c].
void upsample_bilinear2x_align_corners(const float* x, int64_t h, int64_t w, int64_t c,
                                       float* y);

// A 3x3 convolution (stride 1, zero padding 1) over the bilinear x2 upsample
// (align_corners) of a map, with each tap's channel map already applied at the low
// resolution: t [h, w, 9 * c] holds per pixel the nine taps' outputs (tap ky * 3 + kx,
// c channels each), tap_bias [9 * c] (or null: zeros) is added to a tap's outputs, bias
// [c] (or null) to the sum. y [2h, 2w, c]: y[p] = ep(bias + the sum over taps (ky, kx)
// whose pixel p + (ky - 1, kx - 1) lies inside the upsampled map of the upsampled
// (tap outputs + tap bias) there); ep is none or relu. The upsample's coordinates are
// computed in double (lerp weights rounded once to float).
void upsample2x_tap_sum3x3(const float* t, int64_t h, int64_t w, int64_t c,
                           const float* tap_bias, const float* bias, Epilogue ep, float* y);

// torch interpolate(mode="bicubic", align_corners=False, antialias=False) called with a
// scale factor: src = (dst + 0.5) / scale - 0.5, cubic A = -0.75, border indices clamped.
// Output [out_h, out_w, c] (the caller computes floor(in * scale)).
void resize_bicubic_scale(const float* x, int64_t h, int64_t w, int64_t c, double scale_h,
                          double scale_w, int64_t out_h, int64_t out_w, float* y);

// torchvision Resize(BICUBIC, antialias=True) on a float tensor: PIL-compatible cubic
// (a = -0.5), support widened by the downscale factor, no rounding or clamping.
void resize_bicubic_antialias(const float* x, int64_t h, int64_t w, int64_t c, int64_t out_h,
                              int64_t out_w, float* y);

// Pillow's Image.resize(size, BICUBIC) on an 8-bit image (Pillow 9.4 ImagingResample, what
// torchvision's Resize does to a PIL image), bit for bit: cubic a = -0.5 with its support
// widened by the downscale factor, coefficients in 22-bit fixed point, a horizontal pass
// into an 8-bit intermediate, then a vertical one, each rounded and clamped to 0..255; an
// axis whose size does not change is not resampled.
void resize_bicubic_pil(const uint8_t* x, int64_t h, int64_t w, int64_t c, int64_t out_h,
                        int64_t out_w, uint8_t* y);

// torch interpolate(mode="nearest"): src = floor(dst * in / out).
void resize_nearest(const float* x, int64_t h, int64_t w, int64_t c, int64_t out_h,
                    int64_t out_w, float* y);

}  // namespace nemo::kernels
