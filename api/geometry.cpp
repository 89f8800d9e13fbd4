// The C API's pose and detection (api/nemo/nemo.h), over geometry/: without OpenCV
// (NEMO_WITH_OPENCV off) these functions return NEMO_ERROR_UNSUPPORTED.
#include <algorithm>
#include <cstring>

#include "api/geometry_internal.hpp"
#include "nets/preprocess.hpp"

struct nemo_detection {
    uint32_t tag = kDetectionTag;
    nemo::geometry::Detection detection;
    std::vector<nemo::geometry::Box> pose_boxes;  // square_box_around each instance's box
    int batch_size = 8;                           // windows, and pose crops, per decode
};

#if !NEMO_WITH_OPENCV
// Without OpenCV the functions below only say so: their parameters go unused.
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif

using namespace nemo;
using namespace nemo::api_impl;

void nemo::api_impl::unsupported() {
    throw ArgumentError("this nemo library was built without OpenCV (NEMO_WITH_OPENCV=OFF): "
                        "no pose, detection, reconstruction, ICP or alignment");
}

#if NEMO_WITH_OPENCV
namespace nemo::api_impl {

geometry::Box box_of(const nemo_box* b) {
    need(b, "box");
    return {finite(b->x0, "box.x0"), finite(b->y0, "box.y0"), finite(b->x1, "box.x1"),
            finite(b->y1, "box.y1")};
}

geometry::Intrinsics intrinsics_of(const nemo_intrinsics* K) {
    need(K, "K");
    const geometry::Intrinsics k{finite(K->fx, "K.fx"), finite(K->fy, "K.fy"),
                                 finite(K->cx, "K.cx"), finite(K->cy, "K.cy")};
    if (!(k.fx > 0 && k.fy > 0)) bad_argument("K: focal lengths must be positive");
    return k;
}

geometry::PoseParams pose_params_or_model(const nemo_model* m, const nemo_pose_params* params) {
    if (params) return params_of(params);
    nemo_pose_params d;
    nemo_model_pose_params(m, &d);
    return params_of(&d);
}

nemo_pose_options pose_options_of(const nemo_pose_options* options) {
    const nemo_pose_options o = read_struct(options, nemo_pose_options_init, "options");
    if (o.force != 0 && o.force != 1) bad_argument("options.force is ", o.force, " (0 or 1)");
    return o;
}

geometry::PoseParams params_of(const nemo_pose_params* p) {
    need(p, "params");
    const nemo_pose_params q = read_struct(p, nemo_pose_params_init, "params");
    geometry::PoseParams g;
    g.conf_threshold = finite(q.conf_threshold, "params.conf_threshold");
    g.min_points = q.min_points;
    g.ransac_iterations = q.ransac_iterations;
    g.reprojection_error = finite(q.reprojection_error, "params.reprojection_error");
    g.ransac_confidence = finite(q.ransac_confidence, "params.ransac_confidence");
    g.min_inlier_ratio = finite(q.min_inlier_ratio, "params.min_inlier_ratio");
    g.nemo_scale = finite(q.nemo_scale, "params.nemo_scale");
    if (!(g.min_points >= 6 && g.ransac_iterations >= 1 && g.reprojection_error > 0 &&
          g.ransac_confidence > 0 && g.ransac_confidence < 1 && g.min_inlier_ratio >= 0 &&
          g.min_inlier_ratio <= 1 && g.nemo_scale > 0))
        bad_argument("params out of range (min_points >= 6, ransac_iterations >= 1, "
                     "reprojection_error > 0, 0 < ransac_confidence < 1, 0 <= "
                     "min_inlier_ratio <= 1, nemo_scale > 0)");
    return g;
}

void write_pose(const geometry::PoseResult& r, nemo_pose* pose) {
    nemo_pose p;
    nemo_pose_init(&p);
    p.ok = r.ok;
    std::copy(r.T.begin(), r.T.end(), p.T);
    p.inlier_ratio = r.inlier_ratio;
    p.valid_points = r.valid_points;
    p.inliers = r.inliers;
    const size_t n = std::min(r.reason.size(), sizeof p.reason - 1);
    std::memcpy(p.reason, r.reason.data(), n);
    p.reason[n] = 0;
    write_struct(p, pose, "pose");
}

void check_pose_out(nemo_pose* pose) {
    need(pose, "pose");
    check_size(pose->struct_size, sizeof *pose, "pose");
}

geometry::DecodeFn decoder_for(const Model& m, const NemoObject& obj, bool force) {
    return [&m, &obj, force](const std::vector<Tensor>& crops) {
        const DecodedMaps maps = m.decode(obj, crops, {.force = force});
        std::vector<geometry::DecodedMaps> out;
        for (int64_t i = 0; i < int64_t(crops.size()); ++i)
            out.push_back({maps.pts3d[i], maps.conf[i], maps.mask[i], maps.mask_full[i]});
        return out;
    };
}

}  // namespace nemo::api_impl
#endif

namespace {

nemo_status fill_pose_params(nemo_pose_params* params, double conf_threshold) {
    nemo_pose_params_init(params);
    params->conf_threshold = conf_threshold;
    return NEMO_OK;
}

#if NEMO_WITH_OPENCV
// Per-crop maps stacked into rows (depth_scaled and its conf are not kept by geometry).
DecodedMaps stack(const std::vector<geometry::DecodedMaps>& rows) {
    DecodedMaps out;
    if (rows.empty()) return out;
    const auto rows_of = [&](Tensor geometry::DecodedMaps::*member) {
        std::vector<int64_t> shape{int64_t(rows.size())};
        for (int64_t d : (rows[0].*member).shape()) shape.push_back(d);
        Tensor t = Tensor::empty(shape);
        for (size_t i = 0; i < rows.size(); ++i) {
            const Tensor& r = rows[i].*member;
            std::copy(r.values().begin(), r.values().end(), t[int64_t(i)].values().begin());
        }
        return t;
    };
    out.pts3d = rows_of(&geometry::DecodedMaps::pts3d);
    out.conf = rows_of(&geometry::DecodedMaps::conf);
    out.mask = rows_of(&geometry::DecodedMaps::mask);
    out.mask_full = rows_of(&geometry::DecodedMaps::mask_full);
    return out;
}

geometry::DetectParams detect_params_of(const nemo_detect_params& q) {
    if (q.num_window_divisors < 1 || q.num_window_divisors > NEMO_MAX_WINDOW_DIVISORS)
        bad_argument("params.num_window_divisors is ", q.num_window_divisors, " (1 to ",
                     NEMO_MAX_WINDOW_DIVISORS, ")");
    geometry::DetectParams d;
    d.window_divisors.assign(q.window_divisors, q.window_divisors + q.num_window_divisors);
    for (int v : d.window_divisors)
        if (v < 1) bad_argument("params.window_divisors must be >= 1, got ", v);
    d.stride_divisor = q.stride_divisor;
    d.batch_size = q.batch_size;
    d.mask_threshold = finite(q.mask_threshold, "params.mask_threshold");
    d.min_area = q.min_area;
    d.drop_border = q.drop_border != 0;
    if (d.stride_divisor < 1 || d.batch_size < 1 || d.min_area < 0)
        bad_argument("params: stride_divisor and batch_size must be >= 1, min_area >= 0");
    return d;
}

const nemo_detection& detection_of(const nemo_detection* d) {
    return handle(d, kDetectionTag, "detection");
}
#endif

}  // namespace

extern "C" {

void nemo_pose_params_init(nemo_pose_params* p) {
    init_struct(p);
    if (!p) return;
    const geometry::PoseParams d;
    p->conf_threshold = d.conf_threshold;
    p->min_points = d.min_points;
    p->ransac_iterations = d.ransac_iterations;
    p->reprojection_error = d.reprojection_error;
    p->ransac_confidence = d.ransac_confidence;
    p->min_inlier_ratio = d.min_inlier_ratio;
    p->nemo_scale = d.nemo_scale;
}

nemo_status nemo_model_pose_params(const nemo_model* m, nemo_pose_params* params) {
    nemo_status s = guard("nemo_model_pose_params", [&] {
        model_of(m);
        need(params, "params");
    });
    if (s != NEMO_OK) return s;
    const auto& cm = m->model.config().dpt_conf_mode;
    return fill_pose_params(params, geometry::default_conf_threshold(cm.name, cm.vmin, cm.vmax));
}

nemo_status nemo_outputs_pose_params(const nemo_outputs* o, nemo_pose_params* params) {
    nemo_status s = guard("nemo_outputs_pose_params", [&] {
        outputs_of(o);
        need(params, "params");
    });
    if (s != NEMO_OK) return s;
    return fill_pose_params(params, geometry::default_conf_threshold(o->conf_mode, o->conf_min, o->conf_max));
}

void nemo_pose_init(nemo_pose* p) {
    init_struct(p);
    if (!p) return;
    for (int i = 0; i < 4; ++i) p->T[i * 5] = 1;
}

nemo_status nemo_model_crop_box(const nemo_model* m, int64_t height, int64_t width,
                                nemo_box* box) {
    return guard("nemo_model_crop_box", [&] {
        const int64_t side = model_of(m).model.image_size();
        need(box, "box");
        if (height < 1 || width < 1) bad_argument("the image is ", width, " x ", height, " pixels");
        const auto [x0, y0, x1, y1] = center_crop_square(height, width, side);
        *box = {x0, y0, x1, y1};
    });
}

nemo_status nemo_outputs_pose(const nemo_outputs* o, int64_t row, const nemo_box* box,
                              const nemo_intrinsics* K, const nemo_pose_params* params,
                              nemo_pose* pose) {
    return geometry_guard("nemo_outputs_pose", [&] {
#if NEMO_WITH_OPENCV
        const DecodedMaps& maps = outputs_of(o).maps;
        const int64_t rows = maps.pts3d.size(0);
        if (row < 0 || row >= rows) bad_argument("row ", row, " out of range: ", rows, " rows");
        const geometry::Box b = box_of(box);
        const geometry::Intrinsics k = intrinsics_of(K);
        const geometry::PoseParams p = params_of(params);
        check_pose_out(pose);
        write_pose(geometry::estimate_pose(maps.pts3d[row], maps.conf[row], b, k, p), pose);
#endif
    });
}

nemo_status nemo_pose_estimate(const float* pts3d, const float* conf, int64_t side,
                               const nemo_box* box, const nemo_intrinsics* K,
                               const nemo_pose_params* params, nemo_pose* pose) {
    return geometry_guard("nemo_pose_estimate", [&] {
#if NEMO_WITH_OPENCV
        if (side < 1 || side > 4096) bad_argument("side is ", side, " (1 to 4096)");
        need(pts3d, "pts3d");
        need(conf, "conf");
        // Non-finite map values are a data outcome (ok = 0 with a reason), not an error.
        const Tensor P = Tensor::from({side, side, 3}, std::span(pts3d, size_t(side * side * 3)));
        const Tensor C = Tensor::from({side, side}, std::span(conf, size_t(side * side)));
        const geometry::Box b = box_of(box);
        const geometry::Intrinsics k = intrinsics_of(K);
        const geometry::PoseParams p = params_of(params);
        check_pose_out(pose);
        write_pose(geometry::estimate_pose(P, C, b, k, p), pose);
#endif
    });
}

void nemo_pose_options_init(nemo_pose_options* o) { init_struct(o); }

void nemo_detect_params_init(nemo_detect_params* p) {
    init_struct(p);
    if (!p) return;
    const geometry::DetectParams d;
    p->num_window_divisors = int(std::min<size_t>(d.window_divisors.size(), NEMO_MAX_WINDOW_DIVISORS));
    std::copy_n(d.window_divisors.begin(), p->num_window_divisors, p->window_divisors);
    p->stride_divisor = d.stride_divisor;
    p->batch_size = d.batch_size;
    p->mask_threshold = d.mask_threshold;
    p->min_area = d.min_area;
    p->drop_border = d.drop_border;
}

nemo_status nemo_model_detect(const nemo_model* m, const nemo_object* nemo,
                              const nemo_image* image, const nemo_detect_params* params,
                              int force, nemo_detection** detection) {
    return geometry_guard("nemo_model_detect", [&] {
#if NEMO_WITH_OPENCV
        const nemo_model& model = model_of(m);
        const NemoObject& obj = object_of(nemo).obj;
        const Tensor img = images(image, 1, "image")[0];
        need(detection, "detection");
        const nemo_detect_params q = read_struct(params, nemo_detect_params_init, "params");
        const geometry::DetectParams d = detect_params_of(q);
        geometry::ProgressFn progress;
        if (q.progress)
            progress = [&q](int done, int total) { q.progress(done, total, q.user); };
        const ModelThreads threads(model);
        auto out = std::make_unique<nemo_detection>();
        out->detection = geometry::detect(img, decoder_for(model.model, obj, force != 0), d, progress);
        for (const auto& in : out->detection.instances)
            out->pose_boxes.push_back(
                geometry::square_box_around(in.box, int(img.size(1)), int(img.size(0))));
        out->batch_size = d.batch_size;
        *detection = out.release();
#endif
    });
}

nemo_status nemo_detect_window_count(int64_t height, int64_t width,
                                     const nemo_detect_params* params, size_t* count) {
    return geometry_guard("nemo_detect_window_count", [&] {
#if NEMO_WITH_OPENCV
        if (height < 1 || width < 1 || height > (1 << 16) || width > (1 << 16))
            bad_argument("the image is ", width, " x ", height, " pixels (1 to 65536 per side)");
        need(count, "count");
        const nemo_detect_params q = read_struct(params, nemo_detect_params_init, "params");
        *count = geometry::window_layout(int(height), int(width), detect_params_of(q)).size();
#endif
    });
}

void nemo_detection_free(nemo_detection* d) { free_handle(d, kDetectionTag); }

nemo_status nemo_detection_get(const nemo_detection* d, nemo_detection_map which, nemo_array* out) {
    return geometry_guard("nemo_detection_get", [&] {
#if NEMO_WITH_OPENCV
        const geometry::Detection& det = detection_of(d).detection;
        need(out, "out");
        switch (which) {
            case NEMO_DETECTION_AMODAL_CONF: *out = view(det.amodal_conf, "amodal_conf"); return;
            case NEMO_DETECTION_MODAL_CONF: *out = view(det.modal_conf, "modal_conf"); return;
            case NEMO_DETECTION_AMODAL_MASK: *out = view(det.amodal_mask, "amodal_mask"); return;
            case NEMO_DETECTION_MODAL_MASK: *out = view(det.modal_mask, "modal_mask"); return;
        }
        bad_argument("which is ", int(which), " (0 to 3)");
#endif
    });
}

size_t nemo_detection_count(const nemo_detection* d) {
    return d && d->tag == kDetectionTag ? d->detection.instances.size() : 0;
}

void nemo_instance_init(nemo_instance* i) { init_struct(i); }

nemo_status nemo_detection_instance(const nemo_detection* d, size_t i, nemo_instance* instance) {
    return geometry_guard("nemo_detection_instance", [&] {
#if NEMO_WITH_OPENCV
        const nemo_detection& det = detection_of(d);
        const auto& all = det.detection.instances;
        if (i >= all.size()) bad_argument("instance ", i, " out of range: ", all.size(), " instances");
        const geometry::Instance& in = all[i];
        const geometry::Box& pb = det.pose_boxes[i];
        nemo_instance out;
        nemo_instance_init(&out);
        out.box = {in.box.x0, in.box.y0, in.box.x1, in.box.y1};
        out.pose_box = {pb.x0, pb.y0, pb.x1, pb.y1};
        out.area = in.area;
        out.score = in.score;
        out.amodal = view(in.amodal, "amodal");
        out.modal = view(in.modal, "modal");
        write_struct(out, instance, "instance");
#endif
    });
}

nemo_status nemo_model_detection_poses(const nemo_model* m, const nemo_object* nemo,
                                       const nemo_image* image, const nemo_detection* detection,
                                       const nemo_pose_options* options, nemo_pose* poses,
                                       nemo_outputs** maps) {
    return geometry_guard("nemo_model_detection_poses", [&] {
#if NEMO_WITH_OPENCV
        const nemo_model& model = model_of(m);
        need(options, "options");
        const nemo_pose_options o = pose_options_of(options);
        need(o.K, "options.K");
        const NemoObject& obj = object_of(nemo).obj;
        const nemo_detection& det = detection_of(detection);
        const Tensor img = images(image, 1, "image")[0];
        const Tensor& fused = det.detection.amodal_conf;
        if (fused.size(0) != img.size(0) || fused.size(1) != img.size(1))
            bad_argument("image is ", img.size(1), " x ", img.size(0), " pixels, the detection's ",
                         fused.size(1), " x ", fused.size(0), ": give the image it was made from");
        const geometry::Intrinsics k = intrinsics_of(o.K);
        const geometry::PoseParams p = pose_params_or_model(m, o.params);
        const size_t n = det.detection.instances.size();
        if (n > 0) need(poses, "poses");
        for (size_t i = 0; i < n; ++i) check_pose_out(&poses[i]);
        const ModelThreads threads(model);
        std::vector<geometry::DecodedMaps> crops;
        const std::vector<geometry::PoseResult> r = geometry::instance_poses(
            img, det.detection.instances, decoder_for(model.model, obj, o.force == 1), k, p,
            det.batch_size, maps ? &crops : nullptr);
        if (maps) *maps = outputs_for(model.model, stack(crops));
        for (size_t i = 0; i < n; ++i) write_pose(r[i], &poses[i]);
#endif
    });
}

}  // extern "C"
