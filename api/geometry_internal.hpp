#pragma once
// What the C API's geometry files (api/geometry.cpp: pose, detection; api/refine.cpp:
// reconstruction, ICP, alignment) share; not installed. Without OpenCV (NEMO_WITH_OPENCV
// off) geometry/ is not built, and geometry_guard answers NEMO_ERROR_UNSUPPORTED.
#include "api/internal.hpp"
#include "geometry/detect.hpp"  // types and inline defaults only without OpenCV
#include "geometry/pose.hpp"

namespace nemo::api_impl {

[[noreturn]] void unsupported();

// The status of guard(), NEMO_ERROR_UNSUPPORTED when built without OpenCV.
template <class F>
nemo_status geometry_guard(const char* function, F&& f) {
#if NEMO_WITH_OPENCV
    return guard(function, f);
#else
    (void)f;
    const nemo_status s = guard(function, [] { unsupported(); });
    return s == NEMO_ERROR_ARGUMENT ? NEMO_ERROR_UNSUPPORTED : s;
#endif
}

#if NEMO_WITH_OPENCV
// The caller's structs, checked (finite, in range), as geometry's.
geometry::Box box_of(const nemo_box* b);
geometry::Intrinsics intrinsics_of(const nemo_intrinsics* K);
geometry::PoseParams params_of(const nemo_pose_params* p);
// The caller's params, or the model's defaults when NULL.
geometry::PoseParams pose_params_or_model(const nemo_model* m, const nemo_pose_params* params);
// nemo_pose_options over its defaults (NULL: the defaults), force checked.
nemo_pose_options pose_options_of(const nemo_pose_options* options);
// A pose result into the caller's nemo_pose (checked first by check_pose_out).
void write_pose(const geometry::PoseResult& r, nemo_pose* pose);
void check_pose_out(nemo_pose* pose);
// The engine's decoder of one NeMO as geometry's callback.
geometry::DecodeFn decoder_for(const Model& m, const NemoObject& obj, bool force);
#endif

}  // namespace nemo::api_impl
