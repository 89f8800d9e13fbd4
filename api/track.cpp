// The C API's RGB-D tracking (api/nemo/nemo.h, "RGB-D tracking"): the next frame's crop
// from the last accepted pose, and one frame's PnP and ICP over the rows of decoded maps.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>

#include "api/geometry_internal.hpp"
#include "core/timer.hpp"

#if !NEMO_WITH_OPENCV
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif

using namespace nemo;
using namespace nemo::api_impl;

namespace {

template <class S>
void set_reason(S& s, const char* text) {
    std::snprintf(s.reason, sizeof s.reason, "%s", text);
}

// A status of a public entry point called from here, passed on with its message.
void pass_on(nemo_status s) {
    if (s == NEMO_OK) return;
    if (s == NEMO_ERROR_ARGUMENT) throw ArgumentError(nemo_last_error());
    throw Error(nemo_last_error());
}

}  // namespace

void nemo_pose_box_params_init(nemo_pose_box_params* p) {
    init_struct(p);
    if (!p) return;
    p->nemo_scale = 1;
    p->margin = 0.2;
    p->min_side = 16;
}

void nemo_predicted_box_init(nemo_predicted_box* b) { init_struct(b); }

nemo_status nemo_object_pose_box(const nemo_object* nemo, const nemo_pose* pose,
                                 const nemo_intrinsics* K, int64_t height, int64_t width,
                                 const nemo_pose_box_params* params, nemo_predicted_box* box) {
    return geometry_guard("nemo_object_pose_box", [&] {
#if NEMO_WITH_OPENCV
        const Tensor& pts = object_of(nemo).obj.surface_points;
        need(pose, "pose");
        const geometry::Intrinsics k = intrinsics_of(K);
        const nemo_pose_box_params p = read_struct(params, nemo_pose_box_params_init, "params");
        if (!(finite(p.nemo_scale, "params.nemo_scale") > 0) || !(finite(p.margin, "params.margin") >= 0) ||
            !(finite(p.min_side, "params.min_side") >= 0))
            bad_argument("params: nemo_scale > 0, margin >= 0 and min_side >= 0 needed");
        constexpr int64_t kMaxSide = 1 << 16;
        if (height < 1 || width < 1 || height > kMaxSide || width > kMaxSide)
            bad_argument("the image is ", width, " x ", height, " pixels (1 to 65536 per side)");
        need(box, "box");
        nemo_predicted_box out;
        nemo_predicted_box_init(&out);
        if (!pose->ok) {
            set_reason(out, "no pose");
            write_struct(out, box, "box");
            return;
        }
        const double* T = pose->T;
        double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
        bool behind = false;
        for (int64_t i = 0; i < pts.size(0) && !behind; ++i) {
            const float* q = pts.data() + 3 * i;
            double c[3];
            for (int r = 0; r < 3; ++r)
                c[r] = p.nemo_scale * (T[r * 4] * q[0] + T[r * 4 + 1] * q[1] + T[r * 4 + 2] * q[2]) + T[r * 4 + 3];
            behind = !(c[2] > 1e-6);
            const double u = k.fx * c[0] / c[2] + k.cx, v = k.fy * c[1] / c[2] + k.cy;
            x0 = std::min(x0, u), x1 = std::max(x1, u), y0 = std::min(y0, v), y1 = std::max(y1, v);
        }
        // The part in the image; the margin keeps the whole object in the crop after a move.
        x0 = std::max(x0, 0.0), y0 = std::max(y0, 0.0);
        x1 = std::min(x1, double(width)), y1 = std::min(y1, double(height));
        if (behind) {
            set_reason(out, "a point lies at or behind the camera plane");
        } else if (!(x1 > x0 && y1 > y0)) {
            set_reason(out, "the points project outside the image");
        } else {
            const double grow = p.margin * std::max(x1 - x0, y1 - y0);
            const geometry::Box b = geometry::square_box_around({x0 - grow, y0 - grow, x1 + grow, y1 + grow},
                                                                int(width), int(height));
            if (b.width() < p.min_side) {
                std::snprintf(out.reason, sizeof out.reason, "the box is %g pixels, under min_side %g", b.width(),
                              p.min_side);
            } else {
                out.found = 1;
                out.box = {b.x0, b.y0, b.x1, b.y1};
            }
        }
        write_struct(out, box, "box");
#endif
    });
}

void nemo_poses_timings_init(nemo_poses_timings* t) { init_struct(t); }
void nemo_poses_input_init(nemo_poses_input* in) { init_struct(in); }

nemo_status nemo_outputs_poses(const nemo_outputs* outputs, const nemo_poses_input* input,
                               nemo_pose* pnp, nemo_icp_result* icp) {
    return geometry_guard("nemo_outputs_poses", [&] {
#if NEMO_WITH_OPENCV
        const nemo_outputs& o = outputs_of(outputs);
        need(input, "input");
        const nemo_poses_input in = read_struct(input, nemo_poses_input_init, "input");
        const int64_t rows = o.maps.pts3d.size(0);
        if (in.count > size_t(rows)) bad_argument("input.count ", in.count, " > the outputs' ", rows, " rows");
        if (in.count == 0) return;
        need(in.boxes, "input.boxes");
        need(pnp, "pnp");
        const bool depth = in.depth.data != nullptr;
        if (depth) need(icp, "icp");
        if (in.num_nemos > 0) need(in.nemos, "input.nemos");
        if (in.nemo_of)
            for (size_t i = 0; i < in.count; ++i)
                if (in.nemo_of[i] < 0 || size_t(in.nemo_of[i]) >= in.num_nemos)
                    bad_argument("input.nemo_of[", i, "] = ", in.nemo_of[i], " names no NeMO (", in.num_nemos,
                                 " given)");
        // Without a NeMO for a row, refine_pose says whether the ICP source needed one.
        const auto nemo_of = [&](size_t i) -> const nemo_object* {
            const size_t k = in.nemo_of ? size_t(in.nemo_of[i]) : i;
            return k < in.num_nemos ? in.nemos[k] : nullptr;
        };
        nemo_pose_params params;
        if (in.params) params = read_struct(in.params, nemo_pose_params_init, "input.params");
        else pass_on(nemo_outputs_pose_params(outputs, &params));
        nemo_poses_timings t;
        nemo_poses_timings_init(&t);
        for (size_t i = 0; i < in.count; ++i) {
            const Stopwatch row;
            nemo_pose_init(&pnp[i]);
            pass_on(nemo_outputs_pose(outputs, int64_t(i), &in.boxes[i], &in.K, &params, &pnp[i]));
            t.pnp_ms += row.seconds() * 1e3;
            if (depth) {
                const Stopwatch refine;
                nemo_icp_result_init(&icp[i]);
                nemo_refine_input r;
                nemo_refine_input_init(&r);
                r.box = in.boxes[i];
                r.K = in.K;
                r.pnp = &pnp[i];
                r.depth = in.depth;
                r.nemo = nemo_of(i);
                r.params = &params;
                r.icp = in.icp;
                pass_on(nemo_outputs_refine_pose(outputs, int64_t(i), &r, &icp[i]));
                t.icp_ms += refine.seconds() * 1e3;
            }
            if (in.row_ms) in.row_ms[i] = row.seconds() * 1e3;
        }
        if (in.timings) write_struct(t, in.timings, "input.timings");
#endif
    });
}
