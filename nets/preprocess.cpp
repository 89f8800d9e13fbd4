#include "nets/preprocess.hpp"

#include <algorithm>
#include <cstring>

#include "core/error.hpp"
#include "kernels/resample.hpp"

namespace nemo {
namespace {

constexpr float kMean[3] = {0.485f, 0.456f, 0.406f};
constexpr float kStd[3] = {0.229f, 0.224f, 0.225f};

}  // namespace

std::pair<int64_t, int64_t> resized_size(int64_t h, int64_t w, int64_t side) {
    NEMO_CHECK(h > 0 && w > 0 && side > 0, "resized_size: bad sizes ", h, "x", w, " -> ", side);
    // torchvision: int(side * long / short), the division in double (exact for these ints).
    if (h <= w) return {side, int64_t(double(side * w) / double(h))};
    return {int64_t(double(side * h) / double(w)), side};
}

int64_t center_crop_offset(int64_t n, int64_t side) {
    NEMO_CHECK(n >= side, "center crop: axis of ", n, " is shorter than the crop ", side);
    const int64_t d = n - side;
    const int64_t half = d / 2;
    if (d % 2 == 0) return half;
    return half % 2 == 0 ? half : half + 1;  // x.5 rounds to the even neighbour
}

std::array<double, 4> center_crop_square(int64_t h, int64_t w, int64_t side) {
    // Preprocessing scales the shorter side to `side`, then crops the centre: in image
    // pixels that is a square of the shorter side at the crop offset divided by the scale.
    const auto [rh, rw] = resized_size(h, w, side);
    const double f = double(side) / double(std::min(h, w));
    const double x0 = double(center_crop_offset(rw, side)) / f;
    const double y0 = double(center_crop_offset(rh, side)) / f;
    return {x0, y0, x0 + double(side) / f, y0 + double(side) / f};
}

Tensor resize_and_crop(const Tensor& rgb, int64_t side) {
    NEMO_CHECK(rgb.dim() == 3 && rgb.size(2) == 3, "preprocess: image must be [h, w, 3], got ",
               rgb.shape_str());
    const int64_t h = rgb.size(0), w = rgb.size(1);
    const auto [rh, rw] = resized_size(h, w, side);
    Tensor resized = rgb;
    if (rh != h || rw != w) {  // torchvision returns the input unchanged at the target size
        resized = Tensor::empty({rh, rw, 3});
        kernels::resize_bicubic_antialias(rgb.data(), h, w, 3, rh, rw, resized.data());
    }
    const int64_t top = center_crop_offset(rh, side), left = center_crop_offset(rw, side);
    Tensor out = Tensor::empty({side, side, 3});
    for (int64_t y = 0; y < side; ++y)
        std::memcpy(out.data() + y * side * 3, resized.data() + ((y + top) * rw + left) * 3,
                    size_t(side) * 3 * sizeof(float));
    return out;
}

Tensor preprocess_image(const Tensor& rgb, int64_t side) {
    Tensor out = resize_and_crop(rgb, side);
    float* o = out.data();
    for (int64_t i = 0; i < side * side; ++i)
        for (int c = 0; c < 3; ++c) o[i * 3 + c] = (o[i * 3 + c] - kMean[c]) / kStd[c];
    return out;
}

Tensor preprocess_images(std::span<const Tensor> rgb, int64_t side) {
    NEMO_CHECK(!rgb.empty(), "preprocess: no images");
    Tensor out = Tensor::empty({int64_t(rgb.size()), side, side, 3});
    for (size_t i = 0; i < rgb.size(); ++i) {
        const Tensor one = preprocess_image(rgb[i], side);
        std::memcpy(out[int64_t(i)].data(), one.data(), size_t(one.numel()) * sizeof(float));
    }
    return out;
}

}  // namespace nemo
