// The C API's reconstruction, ICP with depth and alignment (api/nemo/nemo.h), over
// geometry/: without OpenCV (NEMO_WITH_OPENCV off) these return NEMO_ERROR_UNSUPPORTED.
#include <algorithm>
#include <cmath>
#include <cstring>

#include "api/geometry_internal.hpp"
#include "geometry/align.hpp"
#include "geometry/icp.hpp"
#include "geometry/mesh.hpp"
#include "geometry/reconstruct.hpp"
#include "nets/preprocess.hpp"

struct nemo_reconstruction {
    uint32_t tag = kReconstructionTag;
    nemo::geometry::Reconstruction rec;
};

#if !NEMO_WITH_OPENCV
// Without OpenCV the functions below only say so: their parameters go unused.
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif

using namespace nemo;
using namespace nemo::api_impl;

namespace {

#if NEMO_WITH_OPENCV
const nemo_reconstruction& reconstruction_of(const nemo_reconstruction* r) {
    return handle(r, kReconstructionTag, "reconstruction");
}

geometry::PoseResult pnp_of(const nemo_pose* pnp) {
    need(pnp, "pnp");
    const nemo_pose p = read_struct(pnp, nemo_pose_init, "pnp");
    geometry::PoseResult r;
    r.ok = p.ok != 0;
    for (int i = 0; i < 16; ++i) r.T[size_t(i)] = finite(p.T[i], "pnp.T");
    return r;
}

Tensor depth_of(const nemo_depth* d) {
    need(d, "depth");
    need(d->data, "depth.data");
    constexpr int64_t kMaxSide = 1 << 16;
    if (d->height < 1 || d->width < 1 || d->height > kMaxSide || d->width > kMaxSide)
        bad_argument("depth is ", d->width, " x ", d->height, " pixels (1 to 65536 per side)");
    // Non-finite values are pixels without a measurement, not errors.
    return Tensor::from({d->height, d->width}, std::span(d->data, size_t(d->height * d->width)));
}

geometry::IcpParams icp_params_of(const nemo_icp_params* p, geometry::IcpSource* source) {
    const nemo_icp_params q = read_struct(p, nemo_icp_params_init, "icp");
    const auto raw = enum_value(q.source);
    if (raw != NEMO_ICP_SOURCE_NEMO && raw != NEMO_ICP_SOURCE_POINTMAP)
        bad_argument("icp.source is ", raw, " (0 nemo, 1 pointmap)");
    *source = raw == NEMO_ICP_SOURCE_NEMO ? geometry::IcpSource::nemo : geometry::IcpSource::pointmap;
    geometry::IcpParams g;
    g.estimate_scale = q.estimate_scale != 0;
    g.max_iterations = q.max_iterations;
    g.min_correspondences = q.min_correspondences;
    g.min_inlier_fraction = finite(q.min_inlier_fraction, "icp.min_inlier_fraction");
    g.max_scale_change = finite(q.max_scale_change, "icp.max_scale_change");
    g.normal_radius = q.normal_radius;
    if (!(g.max_iterations >= 1 && g.min_correspondences >= 7 && g.min_inlier_fraction >= 0 &&
          g.min_inlier_fraction <= 1 && g.max_scale_change > 1 && g.normal_radius >= 1 &&
          g.normal_radius <= 16))
        bad_argument("icp params out of range (max_iterations >= 1, min_correspondences >= 7, "
                     "0 <= min_inlier_fraction <= 1, max_scale_change > 1, 1 <= "
                     "normal_radius <= 16)");
    return g;
}

void write_icp(const geometry::IcpResult& r, nemo_icp_result* result) {
    nemo_icp_result o;
    nemo_icp_result_init(&o);
    o.ok = r.ok;
    std::copy(r.T.begin(), r.T.end(), o.T);
    o.scale = r.scale;
    o.target_points = r.target_points;
    o.correspondences = r.correspondences;
    o.inliers = r.inliers;
    o.inlier_rmse = r.inlier_rmse;
    o.iterations = r.iterations;
    const size_t n = std::min(r.reason.size(), sizeof o.reason - 1);
    std::memcpy(o.reason, r.reason.data(), n);
    o.reason[n] = 0;
    write_struct(o, result, "result");
}

// What both refine functions share once their maps and source points are tensors.
void refine(const geometry::DecodedMaps& maps, const nemo_refine_input& in, const Tensor* points,
            nemo_icp_result* result) {
    const geometry::Box b = box_of(&in.box);
    const geometry::Intrinsics k = intrinsics_of(&in.K);
    const geometry::PoseResult p = pnp_of(in.pnp);
    const Tensor d = depth_of(&in.depth);
    const geometry::PoseParams pp = params_of(in.params);
    geometry::IcpSource source;
    const geometry::IcpParams ip = icp_params_of(in.icp, &source);
    if (source == geometry::IcpSource::nemo && !points)
        bad_argument("icp.source is NEMO_ICP_SOURCE_NEMO: give the NeMO's points (or use "
                     "NEMO_ICP_SOURCE_POINTMAP)");
    need(result, "result");
    check_size(result->struct_size, sizeof *result, "result");
    const Tensor none;
    write_icp(geometry::refine_crop_pose(p, maps, b, k, d, source, points ? *points : none, pp, ip),
              result);
}
#endif

}  // namespace

extern "C" {

// ---- reconstruction ----------------------------------------------------------------------

nemo_status nemo_model_reconstruct(const nemo_model* m, const nemo_object* nemo,
                                   const nemo_image* views, size_t count, const nemo_box* boxes,
                                   const nemo_pose_options* options,
                                   nemo_reconstruction** reconstruction) {
    return geometry_guard("nemo_model_reconstruct", [&] {
#if NEMO_WITH_OPENCV
        const nemo_model& model = model_of(m);
        const nemo_pose_options o = pose_options_of(options);
        const nemo_intrinsics* K = o.K;
        const NemoObject& obj = object_of(nemo).obj;
        const std::vector<Tensor> imgs = images(views, count, "views");
        need(reconstruction, "reconstruction");
        const geometry::PoseParams p = pose_params_or_model(m, o.params);
        const int64_t S = model.model.image_size();
        // Without intrinsics the views still give points; PnP runs on a stand-in camera
        // and its poses are dropped below.
        const geometry::Intrinsics k = K ? intrinsics_of(K) : geometry::Intrinsics{1, 1, 0, 0};
        std::vector<geometry::Box> bx;
        for (size_t i = 0; i < count; ++i) {
            if (K && boxes) {
                bx.push_back(box_of(&boxes[i]));
            } else {
                const auto [x0, y0, x1, y1] = center_crop_square(imgs[i].size(0), imgs[i].size(1), S);
                bx.push_back({x0, y0, x1, y1});
            }
        }
        const ModelThreads threads(model);
        const DecodedMaps maps = model.model.decode(obj, imgs, {.force = o.force == 1});
        std::vector<geometry::ReconstructView> rv;
        for (size_t i = 0; i < count; ++i) {
            const int64_t r = int64_t(i);
            rv.push_back({{maps.pts3d[r], maps.conf[r], maps.mask[r], maps.mask_full[r]},
                          resize_and_crop(imgs[i], S), bx[i], k});
        }
        auto out = std::make_unique<nemo_reconstruction>();
        out->rec = geometry::reconstruct(rv, p);
        if (!K)
            for (auto& v : out->rec.views) {
                v.pose = {};
                v.pose.reason = "no intrinsics given";
                v.camera_to_object = v.pose.T;
            }
        *reconstruction = out.release();
#endif
    });
}

void nemo_reconstruction_free(nemo_reconstruction* r) { free_handle(r, kReconstructionTag); }

nemo_status nemo_reconstruction_points(const nemo_reconstruction* r, nemo_array* xyz,
                                       const uint8_t** rgb) {
    return geometry_guard("nemo_reconstruction_points", [&] {
#if NEMO_WITH_OPENCV
        const geometry::PointCloud& c = reconstruction_of(r).rec.cloud;
        need(xyz, "xyz");
        nemo_array a{};
        a.data = c.xyz.data();
        a.rank = 2;
        a.shape[0] = int64_t(c.size());
        a.shape[1] = 3;
        *xyz = a;
        if (rgb) *rgb = c.rgb.data();
#endif
    });
}

size_t nemo_reconstruction_view_count(const nemo_reconstruction* r) {
    return r && r->tag == kReconstructionTag ? r->rec.views.size() : 0;
}

nemo_status nemo_reconstruction_view(const nemo_reconstruction* r, size_t i, nemo_pose* pose,
                                     int64_t* points) {
    return geometry_guard("nemo_reconstruction_view", [&] {
#if NEMO_WITH_OPENCV
        const auto& views = reconstruction_of(r).rec.views;
        if (i >= views.size()) bad_argument("view ", i, " out of range: ", views.size(), " views");
        check_pose_out(pose);
        need(points, "points");
        write_pose(views[i].pose, pose);
        *points = views[i].points;
#endif
    });
}

// ---- ICP with depth ------------------------------------------------------------------------

void nemo_icp_params_init(nemo_icp_params* p) {
    init_struct(p);
    if (!p) return;
    const geometry::IcpParams d;
    p->source = NEMO_ICP_SOURCE_NEMO;
    p->estimate_scale = d.estimate_scale;
    p->max_iterations = d.max_iterations;
    p->min_correspondences = d.min_correspondences;
    p->min_inlier_fraction = d.min_inlier_fraction;
    p->max_scale_change = d.max_scale_change;
    p->normal_radius = d.normal_radius;
}

void nemo_icp_result_init(nemo_icp_result* r) {
    init_struct(r);
    if (!r) return;
    r->scale = 1;
    for (int i = 0; i < 4; ++i) r->T[i * 5] = 1;
}

void nemo_refine_input_init(nemo_refine_input* in) { init_struct(in); }

nemo_status nemo_outputs_refine_pose(const nemo_outputs* o, int64_t row,
                                     const nemo_refine_input* input, nemo_icp_result* result) {
    return geometry_guard("nemo_outputs_refine_pose", [&] {
#if NEMO_WITH_OPENCV
        const DecodedMaps& maps = outputs_of(o).maps;
        need(input, "input");
        const nemo_refine_input in = read_struct(input, nemo_refine_input_init, "input");
        const int64_t rows = maps.pts3d.size(0);
        if (row < 0 || row >= rows) bad_argument("row ", row, " out of range: ", rows, " rows");
        if (!maps.mask.defined()) bad_argument("outputs have no mask, which ICP needs");
        const Tensor* points = in.nemo ? &object_of(in.nemo).obj.surface_points : nullptr;
        refine({maps.pts3d[row], maps.conf[row], maps.mask[row], Tensor()}, in, points, result);
#endif
    });
}

nemo_status nemo_pose_refine(const float* pts3d, const float* conf, const float* mask,
                             int64_t side, const nemo_refine_input* input,
                             nemo_icp_result* result) {
    return geometry_guard("nemo_pose_refine", [&] {
#if NEMO_WITH_OPENCV
        if (side < 1 || side > 4096) bad_argument("side is ", side, " (1 to 4096)");
        need(pts3d, "pts3d");
        need(conf, "conf");
        need(mask, "mask");
        need(input, "input");
        const nemo_refine_input in = read_struct(input, nemo_refine_input_init, "input");
        const size_t n = size_t(side * side);
        // Non-finite map values are a data outcome, as for PnP.
        const geometry::DecodedMaps maps{Tensor::from({side, side, 3}, std::span(pts3d, 3 * n)),
                                         Tensor::from({side, side}, std::span(conf, n)),
                                         Tensor::from({side, side}, std::span(mask, n)), Tensor()};
        Tensor src;
        if (in.points) {
            if (in.num_points < 1 || in.num_points > (int64_t(1) << 24))
                bad_argument("input.num_points is ", in.num_points, " (1 to 2^24)");
            src = array(in.points, {in.num_points, 3}, "input.points");
        }
        refine(maps, in, in.points ? &src : nullptr, result);
#endif
    });
}

// ---- alignment -----------------------------------------------------------------------------

void nemo_align_params_init(nemo_align_params* p) {
    init_struct(p);
    if (!p) return;
    const geometry::AlignParams d;
    p->k = d.k;
    p->iterations = d.iterations;
    p->learning_rate = d.learning_rate;
    p->huber_delta = d.huber_delta;
    p->translation_divisor = d.translation_divisor;
}

void nemo_alignment_init(nemo_alignment* a) {
    init_struct(a);
    if (!a) return;
    a->scale = 1;
    a->R[0] = a->R[4] = a->R[8] = 1;
}

nemo_status nemo_align_poses(const double* T_est, const double* T_gt, size_t count,
                             const nemo_align_params* params, nemo_alignment* alignment,
                             int* used) {
    return geometry_guard("nemo_align_poses", [&] {
#if NEMO_WITH_OPENCV
        need(T_est, "T_est");
        need(T_gt, "T_gt");
        need(alignment, "alignment");
        check_size(alignment->struct_size, sizeof *alignment, "alignment");
        if (count < 1 || count > (size_t(1) << 20)) bad_argument("count is ", count, " (1 to 2^20)");
        const nemo_align_params q = read_struct(params, nemo_align_params_init, "params");
        geometry::AlignParams g;
        g.k = q.k;
        g.iterations = q.iterations;
        g.learning_rate = finite(q.learning_rate, "params.learning_rate");
        g.huber_delta = finite(q.huber_delta, "params.huber_delta");
        g.translation_divisor = finite(q.translation_divisor, "params.translation_divisor");
        if (!(g.k >= 1 && g.iterations >= 0 && g.learning_rate > 0 && g.huber_delta > 0 &&
              g.translation_divisor > 0))
            bad_argument("params out of range (k >= 1, iterations >= 0, learning_rate, "
                         "huber_delta and translation_divisor > 0)");
        std::vector<geometry::Pose4> est(count), gt(count);
        for (size_t i = 0; i < count; ++i)
            for (size_t j = 0; j < 16; ++j) {
                est[i][j] = finite(T_est[i * 16 + j], "T_est");
                gt[i][j] = finite(T_gt[i * 16 + j], "T_gt");
            }
        const geometry::Alignment a = geometry::align_poses(est, gt, g);
        nemo_alignment out;
        nemo_alignment_init(&out);
        out.scale = a.scale;
        std::copy(a.r.begin(), a.r.end(), out.r);
        std::copy(a.R.begin(), a.R.end(), out.R);
        std::copy(a.t.begin(), a.t.end(), out.t);
        out.loss = a.loss;
        out.num_used = int(a.used.size());
        write_struct(out, alignment, "alignment");
        if (used) std::copy(a.used.begin(), a.used.end(), used);
#endif
    });
}

nemo_status nemo_alignment_apply(const nemo_alignment* alignment, const double T_est[16],
                                 double T[16]) {
    return geometry_guard("nemo_alignment_apply", [&] {
#if NEMO_WITH_OPENCV
        need(alignment, "alignment");
        need(T_est, "T_est");
        need(T, "T");
        const nemo_alignment q = read_struct(alignment, nemo_alignment_init, "alignment");
        geometry::Alignment a;
        a.scale = finite(q.scale, "alignment.scale");
        for (size_t i = 0; i < 3; ++i) a.r[i] = finite(q.r[i], "alignment.r");
        for (size_t i = 0; i < 9; ++i) a.R[i] = finite(q.R[i], "alignment.R");
        for (size_t i = 0; i < 3; ++i) a.t[i] = finite(q.t[i], "alignment.t");
        geometry::Pose4 est;
        for (size_t i = 0; i < 16; ++i) est[i] = finite(T_est[i], "T_est");
        const geometry::Pose4 out = geometry::apply_alignment(a, est);
        std::copy(out.begin(), out.end(), T);
#endif
    });
}

nemo_status nemo_object_mesh_pose(const nemo_object* nemo, const double T[16], double mesh_T[16]) {
    return geometry_guard("nemo_object_mesh_pose", [&] {
#if NEMO_WITH_OPENCV
        const NemoObject& obj = object_of(nemo).obj;
        need(T, "T");
        need(mesh_T, "mesh_T");
        if (!obj.mesh_to_nemo) bad_argument("the NeMO has no mesh_to_nemo (encode it from a mesh)");
        geometry::MeshToNemo f;
        f.scale = obj.mesh_to_nemo->scale;
        std::copy(obj.mesh_to_nemo->rotation.begin(), obj.mesh_to_nemo->rotation.end(), f.R.begin());
        std::copy(obj.mesh_to_nemo->translation.begin(), obj.mesh_to_nemo->translation.end(), f.t.begin());
        geometry::Pose4 P;
        for (size_t i = 0; i < 16; ++i) P[i] = finite(T[i], "T");
        const geometry::Pose4 out = geometry::mesh_pose(P, f);
        std::copy(out.begin(), out.end(), mesh_T);
#endif
    });
}

nemo_status nemo_axis_angle_to_rotation(const double r[3], double R[9]) {
    return geometry_guard("nemo_axis_angle_to_rotation", [&] {
#if NEMO_WITH_OPENCV
        need(r, "r");
        need(R, "R");
        const auto M = geometry::axis_angle_to_rotation(
            {finite(r[0], "r[0]"), finite(r[1], "r[1]"), finite(r[2], "r[2]")});
        std::copy(M.begin(), M.end(), R);
#endif
    });
}

}  // extern "C"
