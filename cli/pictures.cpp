#include "cli/pictures.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/imgproc.hpp>

#include "core/error.hpp"

namespace nemo::cli {
namespace {

uint8_t to_u8(double v) { return uint8_t(std::clamp(v, 0.0, 1.0) * 255.0 + 0.5); }

cv::Mat as_mat(RgbImage& img) { return cv::Mat(img.height, img.width, CV_8UC3, img.pixels.data()); }

RgbImage blank(int h, int w) { return {w, h, std::vector<uint8_t>(size_t(w) * h * 3)}; }

}  // namespace

RgbImage to_rgb8(const Tensor& image) {
    NEMO_CHECK(image.dim() == 3 && image.size(2) == 3, "picture: expected [H,W,3], got ",
               image.shape_str());
    RgbImage out = blank(int(image.size(0)), int(image.size(1)));
    for (int64_t i = 0; i < image.numel(); ++i) out.pixels[i] = to_u8(image.data()[i]);
    return out;
}

RgbImage mask_overlay(const Tensor& image, const Tensor& mask, const Tensor& mask_full) {
    RgbImage out = to_rgb8(image);
    const int64_t n = int64_t(out.width) * out.height;
    NEMO_CHECK(mask.numel() == n && mask_full.numel() == n, "picture: masks ", mask.shape_str(),
               " do not match image ", image.shape_str());
    for (int64_t i = 0; i < n; ++i) {
        uint8_t* p = &out.pixels[i * 3];
        if (mask_full.data()[i] > 0.5f) p[0] = uint8_t((p[0] + 255) / 2);
        if (mask.data()[i] > 0.5f) p[1] = uint8_t((p[1] + 255) / 2);
    }
    return out;
}

RgbImage colour_map(const Tensor& map) {
    NEMO_CHECK(map.dim() == 2, "picture: expected [H,W], got ", map.shape_str());
    const auto [lo_it, hi_it] = std::minmax_element(map.data(), map.data() + map.numel());
    const double lo = *lo_it, span = std::max(double(*hi_it) - lo, 1e-12);
    RgbImage out = blank(int(map.size(0)), int(map.size(1)));
    for (int64_t i = 0; i < map.numel(); ++i) {
        const double t = (map.data()[i] - lo) / span;
        // A short blue -> teal -> yellow ramp (viridis-like endpoints).
        out.pixels[i * 3 + 0] = to_u8(0.27 + t * (0.99 - 0.27) * t);
        out.pixels[i * 3 + 1] = to_u8(0.0 + 0.9 * t);
        out.pixels[i * 3 + 2] = to_u8(0.33 + 0.4 * std::sin(3.14159 * t) - 0.2 * t);
    }
    return out;
}

RgbImage pointmap_rgb(const Tensor& pts3d, const Tensor& conf) {
    NEMO_CHECK(pts3d.dim() == 3 && pts3d.size(2) == 3 && conf.numel() * 3 == pts3d.numel(),
               "picture: expected pts3d [H,W,3] and conf [H,W], got ", pts3d.shape_str(), " and ",
               conf.shape_str());
    std::array<double, 3> lo{1e30, 1e30, 1e30}, hi{-1e30, -1e30, -1e30};
    for (int64_t i = 0; i < conf.numel(); ++i)
        for (int c = 0; c < 3; ++c) {
            lo[c] = std::min(lo[c], double(pts3d.data()[i * 3 + c]));
            hi[c] = std::max(hi[c], double(pts3d.data()[i * 3 + c]));
        }
    RgbImage out = blank(int(pts3d.size(0)), int(pts3d.size(1)));
    for (int64_t i = 0; i < conf.numel(); ++i)
        for (int c = 0; c < 3; ++c)
            out.pixels[i * 3 + c] =
                to_u8((pts3d.data()[i * 3 + c] - lo[c]) / std::max(hi[c] - lo[c], 1e-12));
    return out;
}

void draw_box(RgbImage& img, const api::Box& b, const std::string& label,
              const std::array<uint8_t, 3>& colour) {
    cv::Mat m = as_mat(img);
    const cv::Scalar c(colour[0], colour[1], colour[2]);
    cv::rectangle(m, cv::Point(int(b.x0), int(b.y0)), cv::Point(int(b.x1) - 1, int(b.y1) - 1), c, 2);
    cv::putText(m, label, cv::Point(int(b.x0) + 2, std::max(int(b.y0) - 4, 12)),
                cv::FONT_HERSHEY_SIMPLEX, 0.5, c, 1, cv::LINE_AA);
}

void draw_boxes(RgbImage& img, const std::vector<api::Box>& boxes,
                const std::vector<double>& scores) {
    for (size_t i = 0; i < boxes.size(); ++i) {
        char text[32];
        std::snprintf(text, sizeof text, "%.2f", i < scores.size() ? scores[i] : 0.0);
        draw_box(img, boxes[i], text, {255, 220, 0});
    }
}

void tint_mask(RgbImage& img, const Tensor& mask, const api::Box& box,
               const std::array<uint8_t, 3>& colour) {
    NEMO_CHECK(mask.dim() == 2 && mask.size(0) == mask.size(1), "picture: expected an S x S mask, got ",
               mask.shape_str());
    const int64_t S = mask.size(0);
    const double scale = double(S) / (box.x1 - box.x0);
    const int y0 = std::max(0, int(std::floor(box.y0))), y1 = std::min(img.height, int(std::ceil(box.y1)));
    const int x0 = std::max(0, int(std::floor(box.x0))), x1 = std::min(img.width, int(std::ceil(box.x1)));
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
            const int64_t v = std::clamp(int64_t((y - box.y0) * scale), int64_t(0), S - 1);
            const int64_t u = std::clamp(int64_t((x - box.x0) * scale), int64_t(0), S - 1);
            if (mask.data()[v * S + u] <= 0.5f) continue;
            uint8_t* p = &img.pixels[(size_t(y) * img.width + x) * 3];
            for (int c = 0; c < 3; ++c) p[c] = uint8_t((p[c] + colour[c]) / 2);
        }
}

void draw_pose(RgbImage& img, const double (&T)[16], const api::Intrinsics& K,
               double axis_length, const std::array<double, 3>& lo,
               const std::array<double, 3>& hi) {
    cv::Mat m = as_mat(img);
    auto project = [&](double x, double y, double z, cv::Point& p) {
        const double cx = T[0] * x + T[1] * y + T[2] * z + T[3];
        const double cy = T[4] * x + T[5] * y + T[6] * z + T[7];
        const double cz = T[8] * x + T[9] * y + T[10] * z + T[11];
        if (!(cz > 1e-9)) return false;
        p = cv::Point(int(std::lround(K.fx * cx / cz + K.cx)), int(std::lround(K.fy * cy / cz + K.cy)));
        return true;
    };
    auto line = [&](const std::array<double, 3>& a, const std::array<double, 3>& b, cv::Scalar c) {
        cv::Point pa, pb;
        if (project(a[0], a[1], a[2], pa) && project(b[0], b[1], b[2], pb))
            cv::line(m, pa, pb, c, 2, cv::LINE_AA);
    };
    for (int e = 0; e < 12; ++e) {  // box edges: corners differing in one coordinate
        const int axis = e / 4, rest = e % 4;
        std::array<double, 3> a, b;
        for (int c = 0, bit = 0; c < 3; ++c) {
            if (c == axis) continue;
            a[c] = b[c] = (rest >> bit++) & 1 ? hi[c] : lo[c];
        }
        a[axis] = lo[axis];
        b[axis] = hi[axis];
        line(a, b, cv::Scalar(255, 255, 255));
    }
    const std::array<double, 3> o{0, 0, 0};
    line(o, {axis_length, 0, 0}, cv::Scalar(255, 0, 0));
    line(o, {0, axis_length, 0}, cv::Scalar(0, 255, 0));
    line(o, {0, 0, axis_length}, cv::Scalar(0, 0, 255));
}

void save_png(const std::string& path, const RgbImage& img) {
    write_png(path, img.width, img.height, 3, img.pixels.data());
}

}  // namespace nemo::cli
