// The C API's helpers for client programs (api/nemo/nemo.h, "crops, the model's view,
// clouds, rotations"): what nemo-cpp needs beside the model, so that it reads no internal
// header for them.
#include <cstring>

#include "api/geometry_internal.hpp"
#include "geometry/reconstruct.hpp"
#include "nets/nemo_object.hpp"
#include "nets/preprocess.hpp"

#if !NEMO_WITH_OPENCV
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif

using namespace nemo;
using namespace nemo::api_impl;

namespace {

void copy_out(const Tensor& t, float* out) {
    std::memcpy(out, t.data(), size_t(t.numel()) * sizeof(float));
}

}  // namespace

nemo_status nemo_image_crop(const nemo_image* image, int64_t x0, int64_t y0, int64_t side,
                            float* out) {
    return geometry_guard("nemo_image_crop", [&] {
#if NEMO_WITH_OPENCV
        const Tensor im = images(image, 1, "image")[0];
        constexpr int64_t kMaxCoord = 1 << 20;
        if (side < 1 || side > (1 << 16)) bad_argument("side ", side, " (1 to 65536)");
        if (x0 < -kMaxCoord || x0 > kMaxCoord || y0 < -kMaxCoord || y0 > kMaxCoord)
            bad_argument("x0, y0 ", x0, ", ", y0, " out of range (|x| <= 2^20)");
        need(out, "out");
        copy_out(geometry::crop_square(im, int(x0), int(y0), int(side)), out);
#endif
    });
}

nemo_status nemo_model_view(const nemo_model* model, const nemo_image* image, float* out) {
    return guard("nemo_model_view", [&] {
        const int64_t side = model_of(model).model.image_size();
        const Tensor im = images(image, 1, "image")[0];
        need(out, "out");
        copy_out(resize_and_crop(im, side), out);
    });
}

nemo_status nemo_points_save_ply(const char* path, const float* xyz, const uint8_t* rgb,
                                 int64_t n, int ascii) {
    return geometry_guard("nemo_points_save_ply", [&] {
#if NEMO_WITH_OPENCV
        need(path, "path");
        if (n < 0 || n > (int64_t(1) << 32)) bad_argument("n ", n, " (0 to 2^32 points)");
        if (n > 0) {
            need(xyz, "xyz");
            need(rgb, "rgb");
        }
        geometry::PointCloud cloud;
        cloud.xyz.assign(xyz, xyz + 3 * n);
        cloud.rgb.assign(rgb, rgb + 3 * n);
        geometry::write_ply(path, cloud,
                            ascii ? geometry::PlyFormat::ascii : geometry::PlyFormat::binary_little_endian);
#endif
    });
}

nemo_status nemo_rotation_check(const double R[9], const char* what) {
    return guard("nemo_rotation_check", [&] {
        need(R, "R");
        std::array<double, 9> r;
        std::copy(R, R + 9, r.begin());
        nets::check_rotation(r, what ? what : "R");  // the message names `what` alone
    });
}
