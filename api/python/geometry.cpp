// Pose (PnP on decoded maps), detection, reconstruction, ICP with depth, alignment.
#include "arrays.hpp"
#include "model.hpp"
#include "nemos.hpp"
#include "values.hpp"

#include <pybind11/stl.h>

#include <optional>

namespace nemo_py {

namespace {

// The official _pnp_pose_estimation's RANSAC where it differs from the library's defaults
// (its cv2.solvePnPRansac call: 100000 iterations, 5 pixels, no inlier-ratio check).
api::PoseParams official_pnp() {
    api::PoseParams p;
    p.ransac_iterations = 100000;
    p.reprojection_error = 5.0;
    p.min_inlier_ratio = 0.0;
    return p;
}

// The model's PnP defaults, with the given conf threshold.
api::PoseParams model_pnp(const Model& m, std::optional<double> conf_threshold) {
    api::PoseParams p = m.model.pose_params();
    if (conf_threshold) p.conf_threshold = *conf_threshold;
    return p;
}

py::object pose_matrix(const api::Pose& p) {
    if (!p.ok) return py::none();
    return matrix(p.T, 4, 4);
}

// PnP on every decoded crop (b * t of them), as the official _pnp_pose_estimation: crop k
// was cut along scene_bboxes[k] (square, x0, y0, x1, y1) from an image of the camera
// intrinsic[k] (3x3); one box or camera may serve every crop.
std::vector<api::Pose> estimate_poses(const Model&, py::dict xyz_results, py::handle scene_bboxes,
                                      py::handle intrinsic, double conf_threshold,
                                      double nemo_scale_factor, double confidence, int iterations,
                                      double reprojection_error, double min_inlier_ratio,
                                      bool verbose) {
    for (const char* key : {"pts3d", "conf"})
        if (!xyz_results.contains(key))
            throw py::value_error(std::string("xyz_results: no key `") + key + "`");
    const FloatArray pts = float_array(xyz_results["pts3d"], "pts3d");
    const FloatArray conf = float_array(xyz_results["conf"], "conf");
    if (pts.ndim() != 5 || pts.shape(4) != 3 || conf.ndim() != 4 ||
        !std::equal(conf.shape(), conf.shape() + 4, pts.shape()) || pts.shape(2) != pts.shape(3))
        throw py::value_error("xyz_results: pts3d must be [b, t, S, S, 3] and conf [b, t, S, S], got " +
                              shape_of(pts) + " and " + shape_of(conf));
    const int64_t crops = pts.shape(0) * pts.shape(1), S = pts.shape(2);
    const std::vector<api::Box> boxes = nemo_py::boxes(scene_bboxes, "scene_bboxes", crops, true, "crop");
    const std::vector<api::Intrinsics> K = intrinsics(intrinsic, "intrinsic", crops, "crop");
    api::PoseParams params;
    params.conf_threshold = conf_threshold;
    params.nemo_scale = nemo_scale_factor;
    params.ransac_confidence = confidence;
    params.ransac_iterations = iterations;
    params.reprojection_error = reprojection_error;
    params.min_inlier_ratio = min_inlier_ratio;
    std::vector<api::Pose> poses;
    {
        py::gil_scoped_release release;
        for (int64_t k = 0; k < crops; ++k)
            poses.push_back(api::estimate_pose(pts.data() + k * S * S * 3, conf.data() + k * S * S, S,
                                               boxes[size_t(k)], K[size_t(k)], params));
    }
    if (verbose)
        for (size_t k = 0; k < poses.size(); ++k)
            py::print("PnP for image", k, ":",
                      poses[k].ok ? "inlier ratio " + std::to_string(poses[k].inlier_ratio)
                                  : std::string(poses[k].reason));
    return poses;
}

// A detection (detection_poses takes it back with the same NeMO and image); its arrays are
// read-only views that keep the Python Detection alive.
struct Detection {
    api::Detection detection;
};

Detection detect(const Model& m, const py::dict& nemo, py::handle image, std::vector<int> window_divisors,
                 int stride_divisor, int batch_size, double mask_threshold, int min_area,
                 bool drop_border, bool force) {
    api::DetectParams p;
    if (window_divisors.empty() || window_divisors.size() > NEMO_MAX_WINDOW_DIVISORS)
        throw py::value_error("window_divisors: 1 to " + std::to_string(NEMO_MAX_WINDOW_DIVISORS) + " values");
    std::copy(window_divisors.begin(), window_divisors.end(), p.window_divisors);
    p.num_window_divisors = int(window_divisors.size());
    p.stride_divisor = stride_divisor;
    p.batch_size = batch_size;
    p.mask_threshold = mask_threshold;
    p.min_area = min_area;
    p.drop_border = drop_border;
    const api::Nemo obj = nemo_from_dict(nemo);
    const ImageArray img(image, "image", ImageArray::One);
    py::gil_scoped_release release;
    std::vector<float> pixels;
    return Detection{m.model.detect(obj, img.one(pixels), p, force)};
}

std::vector<api::Pose> detection_poses(const Model& m, const py::dict& nemo, py::handle image,
                                       const Detection& det, py::handle intrinsic,
                                       std::optional<double> conf_threshold, bool force) {
    const api::Intrinsics K = intrinsics(intrinsic, "intrinsic");
    const api::PoseParams params = model_pnp(m, conf_threshold);
    const api::Nemo obj = nemo_from_dict(nemo);
    const ImageArray img(image, "image", ImageArray::One);
    py::gil_scoped_release release;
    std::vector<float> pixels;
    return m.model.detection_poses(obj, img.one(pixels), det.detection, K, params, force);
}

py::dict box_dict(const api::Box& b) {
    py::dict d;
    d["x0"] = b.x0;
    d["y0"] = b.y0;
    d["x1"] = b.x1;
    d["y1"] = b.y1;
    return d;
}

// nemo track's next crop from an accepted pose (nemo_object_pose_box): (box, "") or
// (None, reason).
py::tuple pose_box(const py::dict& nemo, py::handle pose, py::handle intrinsic, int64_t height,
                   int64_t width, double nemo_scale, double margin, double min_side) {
    const api::Nemo obj = nemo_from_dict(nemo);
    const api::Pose p = nemo_py::pose(pose, "pose");
    const api::Intrinsics K = intrinsics(intrinsic, "intrinsic");
    api::PoseBoxParams params;
    params.nemo_scale = nemo_scale;
    params.margin = margin;
    params.min_side = min_side;
    api::PredictedBox b;
    {
        py::gil_scoped_release release;
        b = api::pose_box(obj, p, K, height, width, params);
    }
    if (!b.found) return py::make_tuple(py::none(), std::string(b.reason));
    return py::make_tuple(box_dict(b.box), std::string());
}

py::dict detection_maps(py::object self) {
    const api::Detection& det = self.cast<const Detection&>().detection;
    py::dict out;
    out["amodal_conf"] = view(det.map(NEMO_DETECTION_AMODAL_CONF), self, false);
    out["modal_conf"] = view(det.map(NEMO_DETECTION_MODAL_CONF), self, false);
    out["amodal_mask"] = view(det.map(NEMO_DETECTION_AMODAL_MASK), self, false);
    out["modal_mask"] = view(det.map(NEMO_DETECTION_MODAL_MASK), self, false);
    return out;
}

py::list detection_instances(py::object self) {
    const api::Detection& det = self.cast<const Detection&>().detection;
    py::list out;
    for (size_t i = 0; i < det.size(); ++i) {
        const api::Instance in = det.instance(i);
        py::dict e;
        e["box"] = box_dict(in.box);
        e["pose_box"] = box_dict(in.pose_box);
        e["area"] = in.area;
        e["score"] = in.score;
        e["amodal"] = view(in.amodal, self, false);
        e["modal"] = view(in.modal, self, false);
        out.append(e);
    }
    return out;
}

py::dict reconstruct(const Model& m, const py::dict& nemo, const py::sequence& views,
                     py::object boxes, py::object intrinsic, std::optional<double> conf_threshold,
                     double nemo_scale, int min_points, double min_inlier_ratio, bool force) {
    std::vector<ImageArray> arrays;
    for (const py::handle v : views) arrays.emplace_back(v, "views[i]", ImageArray::One);
    if (arrays.empty()) throw py::value_error("reconstruct: no views given");
    const int64_t n = int64_t(arrays.size());
    const std::vector<api::Box> bx =
        boxes.is_none() ? std::vector<api::Box>() : nemo_py::boxes(boxes, "boxes", n, false, "view");
    std::optional<api::Intrinsics> K;
    if (!intrinsic.is_none()) K = intrinsics(intrinsic, "intrinsic");
    api::PoseParams params = model_pnp(m, conf_threshold);
    params.nemo_scale = nemo_scale;
    params.min_points = min_points;
    params.min_inlier_ratio = min_inlier_ratio;
    const api::Nemo obj = nemo_from_dict(nemo);
    api::Reconstruction rec;
    {
        py::gil_scoped_release release;
        std::vector<std::vector<float>> pixels(arrays.size());
        std::vector<api::Image> images;
        for (size_t i = 0; i < arrays.size(); ++i) images.push_back(arrays[i].one(pixels[i]));
        rec = m.model.reconstruct(obj, images, bx, K ? &*K : nullptr, &params, force);
    }
    py::list vs;
    for (size_t i = 0; i < rec.views(); ++i) {
        const api::Reconstruction::View v = rec.view(i);
        py::dict e;
        e["pose"] = py::cast(v.pose);
        e["points"] = v.points;
        vs.append(e);
    }
    const py::capsule base = keeper(std::move(rec));
    const auto& r = *static_cast<const api::Reconstruction*>(base.get_pointer());
    const Shape shape{py::ssize_t(r.points().shape[0]), 3};
    py::dict d;
    d["points"] = view(r.points().data, shape, base, true);
    d["colors"] = view(r.colors().data(), shape, base, true);
    d["views"] = vs;
    return d;
}

// The keys of `nemo pose --depth`'s "icp" entry, the refined "T" beside them.
py::dict icp_dict(const api::IcpResult& r) {
    py::dict d;
    d["ok"] = r.ok != 0;
    d["T"] = matrix(r.T, 4, 4);
    d["scale"] = r.scale;
    d["inlier_rmse"] = r.inlier_rmse;
    d["inliers"] = r.inliers;
    d["correspondences"] = r.correspondences;
    d["depth_points"] = r.target_points;
    d["iterations"] = r.iterations;
    d["reason"] = std::string(r.reason);
    return d;
}

py::dict refine_pose(const Model& m, py::handle pose, const py::dict& maps, py::handle box,
                     py::handle intrinsic, py::handle depth, py::object nemo,
                     std::optional<double> conf_threshold, double nemo_scale, bool rigid) {
    for (const char* key : {"pts3d", "conf", "mask"})
        if (!maps.contains(key)) throw py::value_error(std::string("maps: no key `") + key + "`");
    const FloatArray pts = float_array(maps["pts3d"], "pts3d"), conf = float_array(maps["conf"], "conf"),
                     mask = float_array(maps["mask"], "mask");
    const py::ssize_t S = pts.ndim() == 3 ? pts.shape(0) : 0;
    if (pts.ndim() != 3 || pts.shape(1) != S || pts.shape(2) != 3 || conf.ndim() != 2 ||
        conf.shape(0) != S || conf.shape(1) != S || mask.ndim() != 2 || mask.shape(0) != S ||
        mask.shape(1) != S)
        throw py::value_error("maps: one crop's pts3d [S, S, 3], conf and mask [S, S] expected, got " +
                              shape_of(pts) + ", " + shape_of(conf) + " and " + shape_of(mask));
    const api::Pose pnp = nemo_py::pose(pose, "pose");
    const FloatArray d = float_array(depth, "depth");
    if (d.ndim() != 2) throw py::value_error("depth must be [H, W] metres, got shape " + shape_of(d));
    api::IcpParams icp;
    icp.estimate_scale = !rigid;
    icp.source = nemo.is_none() ? NEMO_ICP_SOURCE_POINTMAP : NEMO_ICP_SOURCE_NEMO;
    FloatArray points;
    if (!nemo.is_none()) points = nemo_field(nemo.cast<py::dict>(), "surface_points");
    api::PoseParams params = model_pnp(m, conf_threshold);
    params.nemo_scale = nemo_scale;
    const api::Box b = nemo_py::box(box, "box");
    const api::Intrinsics K = intrinsics(intrinsic, "intrinsic");
    const nemo_depth dv{d.data(), d.shape(0), d.shape(1)};
    const std::span<const float> src = nemo.is_none() ? std::span<const float>()
                                                      : std::span(points.data(), size_t(points.size()));
    api::IcpResult r;
    {
        py::gil_scoped_release release;
        r = api::refine_pose(pts.data(), conf.data(), mask.data(), S, b, K, pnp, dv, src, params, icp);
    }
    return icp_dict(r);
}

py::dict align_poses(py::handle T_est, py::handle T_gt, int k, int iterations, double learning_rate,
                     double huber_delta, double translation_divisor) {
    const std::vector<double> e = poses(T_est, "T_est");
    const std::vector<double> g = doubles(T_gt, "T_gt", py::ssize_t(e.size()));
    api::AlignParams p;
    p.k = k;
    p.iterations = iterations;
    p.learning_rate = learning_rate;
    p.huber_delta = huber_delta;
    p.translation_divisor = translation_divisor;
    api::Alignment a;
    {
        py::gil_scoped_release release;
        a = api::align_poses(e, g, p);
    }
    py::dict d;
    d["scale"] = a.scale;
    d["r"] = matrix(a.r, 1, 3).attr("reshape")(3);
    d["R"] = matrix(a.R, 3, 3);
    d["t"] = matrix(a.t, 1, 3).attr("reshape")(3);
    d["loss"] = a.loss;
    d["used"] = a.used;
    return d;
}

py::array_t<double> apply_alignment(const py::dict& alignment, py::handle T_est) {
    api::Alignment a;
    for (const char* key : {"scale", "R", "t"})
        if (!alignment.contains(key)) throw py::value_error(std::string("alignment: no key `") + key + "`");
    a.scale = alignment["scale"].cast<double>();
    const std::vector<double> R = doubles(alignment["R"], "alignment R", 9),
                              t = doubles(alignment["t"], "alignment t", 3);
    std::copy(R.begin(), R.end(), a.R);
    std::copy(t.begin(), t.end(), a.t);
    const api::Pose est = pose(T_est, "T_est");
    std::array<double, 16> T;
    std::copy(est.T, est.T + 16, T.begin());
    const std::array<double, 16> out = api::apply_alignment(a, T);
    return matrix(out.data(), 4, 4);
}

py::array_t<double> axis_angle_to_rotation(py::handle r) {
    const std::vector<double> v = doubles(r, "r", 3);
    const std::array<double, 9> R = api::axis_angle_to_rotation({v[0], v[1], v[2]});
    return matrix(R.data(), 3, 3);
}

}  // namespace

void bind_geometry(py::module_& m) {
    py::class_<api::Pose>(m, "PoseResult",
                          "One crop's PnP: ok, T (4x4 or None), inlier_ratio, valid_points, "
                          "inliers, reason (why not ok)")
        .def_property_readonly("ok", [](const api::Pose& p) { return p.ok != 0; })
        .def_property_readonly("T", &pose_matrix)
        .def_readonly("inlier_ratio", &api::Pose::inlier_ratio)
        .def_readonly("valid_points", &api::Pose::valid_points)
        .def_readonly("inliers", &api::Pose::inliers)
        .def_property_readonly("reason", [](const api::Pose& p) { return std::string(p.reason); })
        .def("__repr__", [](const api::Pose& p) {
            return p.ok ? "PoseResult(ok, inlier_ratio=" + std::to_string(p.inlier_ratio) + ")"
                        : "PoseResult(failed: " + std::string(p.reason) + ")";
        });
    py::class_<Detection>(m, "Detection",
                          "model.detect's result: the fused maps and the instances by score")
        .def("__len__", [](const Detection& d) { return d.detection.size(); })
        .def_property_readonly("maps", &detection_maps)
        .def_property_readonly("instances", &detection_instances);

    const api::PoseParams official = official_pnp(), library;
    const api::DetectParams detect_defaults;
    const api::AlignParams align_defaults;
    auto model = py::reinterpret_borrow<py::class_<Model>>(m.attr("Model"));
    model.def("estimate_poses", &estimate_poses, py::arg("xyz_results"), py::arg("scene_bboxes"),
              py::arg("intrinsic"), py::arg("conf_threshold") = official.conf_threshold,
              py::arg("nemo_scale_factor") = official.nemo_scale,
              py::arg("confidence") = official.ransac_confidence,
              py::arg("iterationsCount") = official.ransac_iterations,
              py::arg("reprojectionError") = official.reprojection_error,
              py::arg("min_inlier_ratio") = official.min_inlier_ratio, py::arg("verbose") = false,
              "forward(\"pnp_pose_estimation\", ...)'s work with a PoseResult per crop (its reason "
              "when it fails).");
    model.def("detect", &detect, py::arg("nemo"), py::arg("image"),
              py::arg("window_divisors") =
                  std::vector<int>(detect_defaults.window_divisors,
                                   detect_defaults.window_divisors + detect_defaults.num_window_divisors),
              py::arg("stride_divisor") = detect_defaults.stride_divisor,
              py::arg("batch_size") = detect_defaults.batch_size,
              py::arg("mask_threshold") = detect_defaults.mask_threshold,
              py::arg("min_area") = detect_defaults.min_area,
              py::arg("drop_border") = detect_defaults.drop_border != 0, py::arg("force") = false,
              "Every instance of the NeMO's object in image [3, H, W] (sliding windows, fused): a Detection");
    model.def("detection_poses", &detection_poses, py::arg("nemo"), py::arg("image"), py::arg("detection"),
              py::arg("intrinsic"), py::arg("conf_threshold") = py::none(), py::arg("force") = false,
              "A PoseResult per detected instance (its pose_box cropped, decoded, PnP; the "
              "model's confidence threshold unless given)");
    model.def("reconstruct", &reconstruct, py::arg("nemo"), py::arg("views"), py::arg("boxes") = py::none(),
              py::arg("intrinsic") = py::none(), py::arg("conf_threshold") = py::none(),
              py::arg("nemo_scale") = library.nemo_scale, py::arg("min_points") = library.min_points,
              py::arg("min_inlier_ratio") = library.min_inlier_ratio, py::arg("force") = false,
              "nemo reconstruct: views (each [3, H, W], any size, the model's preprocessing) decoded "
              "against the NeMO; their confident pixels, coloured by the crop the model saw, fused in "
              "the NeMO frame. With intrinsic (3x3) each view's camera pose by PnP, cut along "
              "boxes [n, 4] (default: the preprocessing crop). Returns points [n, 3], colors [n, 3] "
              "uint8 and views [{pose, points}].");
    model.def("refine_pose", &refine_pose, py::arg("pose"), py::arg("maps"), py::arg("box"),
              py::arg("intrinsic"), py::arg("depth"), py::arg("nemo") = py::none(),
              py::arg("conf_threshold") = py::none(), py::arg("nemo_scale") = library.nemo_scale,
              py::arg("rigid") = api::IcpParams().estimate_scale == 0,
              "nemo pose --depth: a PoseResult (or a 4x4 pose) of one crop (maps: its pts3d [S, S, 3], conf, mask "
              "[S, S]; box: the square box it was cut along) refined by point-to-plane ICP against "
              "depth [H, W] (metres) inside its mask; source: the NeMO dict's surface points, or "
              "without nemo the confident pointmap pixels. Returns the icp entry's keys and T.");
    const api::PoseBoxParams box_defaults;
    m.def("pose_box", &pose_box, py::arg("nemo"), py::arg("pose"), py::arg("intrinsic"), py::arg("height"),
          py::arg("width"), py::arg("nemo_scale") = box_defaults.nemo_scale,
          py::arg("margin") = box_defaults.margin, py::arg("min_side") = box_defaults.min_side,
          "nemo track's crop from the last pose: the NeMO dict's surface points (times nemo_scale) "
          "projected with intrinsic (3x3) at pose (a PoseResult or 4x4), their box in the height x "
          "width image grown by margin and made square. Returns ({x0, y0, x1, y1}, '') or (None, "
          "reason) when the pose is not ok, a point is behind the camera, none is in the image, or "
          "the box is under min_side pixels.");
    m.def("align_poses", &align_poses, py::arg("T_est"), py::arg("T_gt"), py::arg("k") = align_defaults.k,
          py::arg("iterations") = align_defaults.iterations,
          py::arg("learning_rate") = align_defaults.learning_rate,
          py::arg("huber_delta") = align_defaults.huber_delta,
          py::arg("translation_divisor") = align_defaults.translation_divisor,
          "The paper's Algorithm 1: T_est, T_gt [n, 4, 4] object-to-camera poses of the same "
          "templates -> {scale, r, R, t, loss, used}");
    m.def("apply_alignment", &apply_alignment, py::arg("alignment"), py::arg("T_est"),
          "An estimate [4, 4] corrected by align_poses' result: [R_est R, s (R_est t + t_est)]");
    m.def("axis_angle_to_rotation", &axis_angle_to_rotation, py::arg("r"),
          "Rodrigues: axis-angle (radians) -> [3, 3] rotation");
}

}  // namespace nemo_py
