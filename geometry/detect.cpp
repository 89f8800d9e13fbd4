#include "geometry/detect.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include <opencv2/imgproc.hpp>

#include "core/error.hpp"

namespace nemo::geometry {
namespace {

void check_image(const Tensor& image, const char* who) {
    NEMO_CHECK(image.dim() == 3 && image.size(2) == 3 && image.size(0) >= 1 && image.size(1) >= 1,
               who, ": image must be [H, W, 3], got ", image.shape_str());
}

int windows_along(int length, int side, int stride) {
    // ceil((length - side) / stride) + 1, the last window reaching into the padding
    return length <= side ? 1 : (length - side + stride - 1) / stride + 1;
}

// Overlap-averaging accumulator for one window size over the padded canvas.
struct Canvas {
    int h = 0, w = 0;
    std::vector<double> amodal, modal;
    std::vector<int> count;
};

// Checks a decoded mask and returns it as [S, S] data.
const float* mask_data(const Tensor& m, const char* name, int64_t& S) {
    NEMO_CHECK(m.dim() == 2 && m.size(0) == m.size(1) && m.size(0) >= 1,
               "detect: decoder returned ", name, " of shape ", m.shape_str(),
               ", expected [S, S]");
    S = m.size(0);
    for (float v : m.values())
        NEMO_CHECK(std::isfinite(v), "detect: decoder returned a non-finite ", name);
    return m.data();
}

void accumulate(Canvas& canvas, const Window& win, const DecodedMaps& maps) {
    int64_t S = 0, S2 = 0;
    const float* full = mask_data(maps.mask_full, "mask_full", S);
    const float* modal = mask_data(maps.mask, "mask", S2);
    NEMO_CHECK(S == S2, "detect: decoder returned mask ", maps.mask.shape_str(),
               " and mask_full ", maps.mask_full.shape_str(), " of different sizes");
    const std::vector<int> idx = nearest_source_indices(int(S), win.side);
    for (int r = 0; r < win.side; ++r) {
        const int64_t src_row = int64_t(idx[r]) * S;
        const int64_t dst_row = int64_t(win.y0 + r) * canvas.w + win.x0;
        for (int c = 0; c < win.side; ++c) {
            canvas.amodal[dst_row + c] += full[src_row + idx[c]];
            canvas.modal[dst_row + c] += modal[src_row + idx[c]];
            canvas.count[dst_row + c] += 1;
        }
    }
}

std::vector<Instance> find_instances(const Detection& d, const DetectParams& params) {
    const int H = int(d.amodal_mask.size(0)), W = int(d.amodal_mask.size(1));
    cv::Mat bin(H, W, CV_8U);
    for (int i = 0; i < H * W; ++i) bin.data[i] = d.amodal_mask.data()[i] > 0 ? 1 : 0;
    cv::Mat labels, stats, centroids;
    const int n = cv::connectedComponentsWithStats(bin, labels, stats, centroids, 8, CV_32S);

    std::vector<Instance> out;
    for (int l = 1; l < n; ++l) {
        const int x = stats.at<int>(l, cv::CC_STAT_LEFT), y = stats.at<int>(l, cv::CC_STAT_TOP);
        const int w = stats.at<int>(l, cv::CC_STAT_WIDTH), h = stats.at<int>(l, cv::CC_STAT_HEIGHT);
        const int area = stats.at<int>(l, cv::CC_STAT_AREA);
        if (area < params.min_area) continue;
        if (params.drop_border && (x == 0 || y == 0 || x + w == W || y + h == H)) continue;
        Instance inst;
        inst.box = {double(x), double(y), double(x + w), double(y + h)};
        inst.area = area;
        inst.amodal = Tensor({H, W});
        inst.modal = Tensor({H, W});
        double sum = 0;
        for (int r = y; r < y + h; ++r)
            for (int c = x; c < x + w; ++c) {
                const int i = r * W + c;
                if (labels.at<int>(r, c) == l) {
                    inst.amodal.data()[i] = 1;
                    sum += d.amodal_conf.data()[i];
                }
                inst.modal.data()[i] = d.modal_mask.data()[i];
            }
        inst.score = sum / area;
        out.push_back(std::move(inst));
    }
    std::stable_sort(out.begin(), out.end(),
                     [](const Instance& a, const Instance& b) { return a.score > b.score; });
    return out;
}

}  // namespace

std::vector<int> nearest_source_indices(int in, int out) {
    NEMO_CHECK(in >= 1 && out >= 1, "nearest_source_indices: sizes ", in, " -> ", out,
               " must be >= 1");
    std::vector<int> idx(out);
    // float on purpose: torch computes the scale and the product in float, which decides
    // the rounding at exact multiples (64 -> 100: index 50 maps to 32, not 31).
    const float scale = float(in) / float(out);
    for (int j = 0; j < out; ++j)
        idx[j] = in == out ? j : std::min(int(std::floor(float(j) * scale)), in - 1);
    return idx;
}

std::vector<Window> window_layout(int height, int width, const DetectParams& params) {
    NEMO_CHECK(height >= 1 && width >= 1, "window_layout: image size ", height, " x ", width);
    NEMO_CHECK(!params.window_divisors.empty(), "detect: no window sizes given");
    NEMO_CHECK(params.stride_divisor >= 1, "detect: stride_divisor = ", params.stride_divisor,
               " must be >= 1");
    std::vector<Window> out;
    for (size_t k = 0; k < params.window_divisors.size(); ++k) {
        const int d = params.window_divisors[k];
        NEMO_CHECK(d >= 1, "detect: window divisor ", d, " must be >= 1");
        const int side = std::min(height, width) / d;
        NEMO_CHECK(side >= 1, "detect: window side min(", height, ", ", width, ") / ", d,
                   " is 0");
        const int stride = std::max(1, side / params.stride_divisor);
        const int ny = windows_along(height, side, stride), nx = windows_along(width, side, stride);
        for (int j = 0; j < ny; ++j)
            for (int i = 0; i < nx; ++i) out.push_back({i * stride, j * stride, side, int(k)});
    }
    return out;
}

Tensor crop_square(const Tensor& image, int x0, int y0, int side) {
    check_image(image, "crop_square");
    NEMO_CHECK(side >= 1, "crop_square: side ", side, " must be >= 1");
    const int H = int(image.size(0)), W = int(image.size(1));
    Tensor out({side, side, 3});
    const int c0 = std::clamp(x0, 0, W), c1 = std::clamp(x0 + side, 0, W);
    if (c1 <= c0) return out;
    for (int r = std::max(0, -y0); r < side && y0 + r < H; ++r)
        std::memcpy(out.data() + (int64_t(r) * side + (c0 - x0)) * 3,
                    image.data() + (int64_t(y0 + r) * W + c0) * 3,
                    size_t(c1 - c0) * 3 * sizeof(float));
    return out;
}

Detection detect(const Tensor& image, const DecodeFn& decode, const DetectParams& params,
                 const ProgressFn& progress) {
    check_image(image, "detect");
    NEMO_CHECK(params.batch_size >= 1, "detect: batch_size ", params.batch_size, " must be >= 1");
    NEMO_CHECK(decode, "detect: no decoder given");
    const int H = int(image.size(0)), W = int(image.size(1));
    const std::vector<Window> windows = window_layout(H, W, params);

    // One canvas per window size, big enough for its padded windows.
    std::vector<Canvas> canvases(params.window_divisors.size());
    for (const Window& w : windows) {
        Canvas& c = canvases[w.size_index];
        c.h = std::max(c.h, w.y0 + w.side);
        c.w = std::max(c.w, w.x0 + w.side);
    }
    for (Canvas& c : canvases) {
        c.amodal.assign(size_t(c.h) * c.w, 0.0);
        c.modal.assign(size_t(c.h) * c.w, 0.0);
        c.count.assign(size_t(c.h) * c.w, 0);
    }

    const int total = int(windows.size());
    for (int b0 = 0; b0 < total; b0 += params.batch_size) {
        const int b1 = std::min(total, b0 + params.batch_size);
        std::vector<Tensor> crops;
        for (int wi = b0; wi < b1; ++wi)
            crops.push_back(crop_square(image, windows[wi].x0, windows[wi].y0, windows[wi].side));
        const std::vector<DecodedMaps> maps = decode(crops);
        NEMO_CHECK(maps.size() == crops.size(), "detect: decoder returned ", maps.size(),
                   " results for ", crops.size(), " windows");
        for (int wi = b0; wi < b1; ++wi)
            accumulate(canvases[windows[wi].size_index], windows[wi], maps[wi - b0]);
        if (progress) progress(b1, total);
    }

    Detection d;
    d.amodal_conf = Tensor({H, W});
    d.modal_conf = Tensor({H, W});
    d.amodal_mask = Tensor({H, W});
    d.modal_mask = Tensor({H, W});
    const double nsizes = double(canvases.size());
    for (const Canvas& c : canvases)
        for (int r = 0; r < H; ++r)
            for (int x = 0; x < W; ++x) {
                const size_t ci = size_t(r) * c.w + x;
                const int i = r * W + x;
                const double a = c.amodal[ci] / c.count[ci], m = c.modal[ci] / c.count[ci];
                d.amodal_conf.data()[i] += float(a / nsizes);
                d.modal_conf.data()[i] += float(m / nsizes);
                if (a > params.mask_threshold) d.amodal_mask.data()[i] = 1;
                if (m > params.mask_threshold) d.modal_mask.data()[i] = 1;
            }
    d.instances = find_instances(d, params);
    return d;
}

Box square_box_around(const Box& box, int width, int height) {
    NEMO_CHECK(width >= 1 && height >= 1, "square_box_around: image size ", width, " x ", height);
    NEMO_CHECK(std::isfinite(box.x0) && std::isfinite(box.y0) && box.width() > 0 &&
                   box.height() > 0 && std::isfinite(box.width()) && std::isfinite(box.height()),
               "square_box_around: box [", box.x0, ", ", box.y0, ", ", box.x1, ", ", box.y1,
               "] must be finite and non-empty");
    const double side = std::ceil(std::max(box.width(), box.height()));
    auto place = [side](double lo, double len, int limit) {
        double start = std::floor(lo - (side - len) / 2);
        if (side <= limit) start = std::clamp(start, 0.0, double(limit) - side);
        return start;
    };
    const double x0 = place(box.x0, box.width(), width), y0 = place(box.y0, box.height(), height);
    return {x0, y0, x0 + side, y0 + side};
}

std::vector<PoseResult> instance_poses(const Tensor& image, const std::vector<Instance>& instances,
                                       const DecodeFn& decode, const Intrinsics& K,
                                       const PoseParams& params, int batch_size,
                                       std::vector<DecodedMaps>* maps_out) {
    check_image(image, "instance_poses");
    NEMO_CHECK(batch_size >= 1, "instance_poses: batch_size ", batch_size, " must be >= 1");
    NEMO_CHECK(decode, "instance_poses: no decoder given");
    const int H = int(image.size(0)), W = int(image.size(1));
    std::vector<Box> boxes;
    for (const Instance& inst : instances) boxes.push_back(square_box_around(inst.box, W, H));
    std::vector<PoseResult> out;
    for (size_t b0 = 0; b0 < boxes.size(); b0 += size_t(batch_size)) {
        const size_t b1 = std::min(boxes.size(), b0 + size_t(batch_size));
        std::vector<Tensor> crops;
        for (size_t i = b0; i < b1; ++i)
            crops.push_back(crop_square(image, int(boxes[i].x0), int(boxes[i].y0),
                                        int(boxes[i].width())));
        const std::vector<DecodedMaps> maps = decode(crops);
        NEMO_CHECK(maps.size() == crops.size(), "instance_poses: decoder returned ", maps.size(),
                   " results for ", crops.size(), " crops");
        for (size_t i = b0; i < b1; ++i)
            out.push_back(estimate_pose(maps[i - b0].pts3d, maps[i - b0].conf, boxes[i], K, params));
        if (maps_out) maps_out->insert(maps_out->end(), maps.begin(), maps.end());
    }
    return out;
}

}  // namespace nemo::geometry
