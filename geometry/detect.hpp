#pragma once
// Detection and segmentation in a whole image (reference-model.md section 9).
//
// Square windows of a few sizes slide over the image (zero padding right/bottom), every
// window is decoded against the NeMO, its S x S masks are resized back to the window with
// nearest and averaged where windows overlap. Per window size the average is thresholded;
// the sizes are combined as in the published detection example (DLR-RM/NeMO
// examples/run_detection_on_video.py): the fused mask is the union of the per-size binary
// masks (their mean > 0), the fused confidence the mean of the per-size averages.
// Instances are the 8-connected components of the fused amodal mask.
//
// The decoder is a callback, so geometry needs no network code.
#include <functional>
#include <vector>

#include "core/tensor.hpp"
#include "geometry/pose.hpp"

namespace nemo::geometry {

struct DetectParams {
    // Window sides min(H, W) / d (integer division) for each d: the paper uses {1, 2}, the
    // published examples {1, 2, 3}.
    std::vector<int> window_divisors{1, 2};
    int stride_divisor = 3;       // stride = side / stride_divisor (at least 1)
    int batch_size = 8;           // windows per decode call
    double mask_threshold = 0.5;  // per size: overlap average > threshold
    int min_area = 32 * 32;       // components with fewer pixels are dropped (examples)
    bool drop_border = true;      // drop components touching the image border (paper)
};

// One window: [x0, x0 + side) x [y0, y0 + side) in image pixels (may reach into padding).
struct Window {
    int x0 = 0, y0 = 0, side = 0;
    int size_index = 0;  // index into params.window_divisors
};

// All windows, size by size in the order of params.window_divisors, row-major within a
// size: per axis ceil((L - side) / stride) + 1 windows at multiples of the stride.
std::vector<Window> window_layout(int height, int width, const DetectParams& params);

// The decoder: window crops (float [side, side, 3] RGB in [0, 1], padding zero; sides may
// differ within one call) -> one DecodedMaps per crop, same order. Only mask and mask_full
// ([S, S], any S) are used by detection; the callback does its own resize to S.
using DecodeFn = std::function<std::vector<DecodedMaps>(const std::vector<Tensor>& crops)>;
// Called after each decoded batch with the number of windows done so far and the total.
using ProgressFn = std::function<void(int done, int total)>;

struct Instance {
    Box box;            // bounding box of the component, [x0, x1) x [y0, y1), integers
    int area = 0;       // pixels in the component
    double score = 0;   // mean fused amodal confidence over the component
    Tensor amodal;      // [H, W] 1 on the component, 0 elsewhere
    Tensor modal;       // [H, W] fused modal mask inside the box (as the examples do)
};

struct Detection {
    Tensor amodal_conf, modal_conf;  // [H, W] fused confidences
    Tensor amodal_mask, modal_mask;  // [H, W] fused 0/1 masks
    std::vector<Instance> instances;  // by descending score
};

// image: [H, W, 3] RGB float in [0, 1].
Detection detect(const Tensor& image, const DecodeFn& decode, const DetectParams& params = {},
                 const ProgressFn& progress = {});

// torch interpolate(mode="nearest") source index of every output index, in torch's float
// arithmetic (src = floor(float(dst) * (float(in) / out)), clamped), which is what the
// reference's resize of the S x S masks does.
std::vector<int> nearest_source_indices(int in, int out);

// [side, side, 3] crop of an [H, W, 3] image at integer (x0, y0); outside is zero.
Tensor crop_square(const Tensor& image, int x0, int y0, int side);

// The square box for pose estimation around a detection box: side = the larger of the
// box's width and height (rounded up to an integer), centred on the box (integer corner,
// rounded down), then shifted to lie inside the image when it fits there; a square larger
// than the image stays centred and crop_square pads it.
Box square_box_around(const Box& box, int width, int height);

// Pose per instance: crop square_box_around(instance box), decode (batches of batch_size
// crops), estimate_pose on each. Results are in the order of `instances`; `maps`, when
// given, receives each crop's decoded maps (for a depth refinement).
std::vector<PoseResult> instance_poses(const Tensor& image, const std::vector<Instance>& instances,
                                       const DecodeFn& decode, const Intrinsics& K,
                                       const PoseParams& params, int batch_size = 8,
                                       std::vector<DecodedMaps>* maps = nullptr);

}  // namespace nemo::geometry
