// PnP on one decoded 224 x 224 crop: a present object (a tilted plane seen at 0.9 m, 20 %
// outliers, 0.5 px noise, every pixel confident) against maps of no object (NeMO points at
// random), by estimate_pose and by the OpenCV solvePnPRansac(SQPnP) call it replaced.
// Counters: hypotheses drawn and points projected (estimate_pose only).
#include <benchmark/benchmark.h>

#include <opencv2/calib3d.hpp>
#include <random>
#include <vector>

#include "geometry/pose.hpp"

namespace nemo::bench {
namespace {

constexpr int kS = 224;
const geometry::Intrinsics kK{600, 600, 112, 112};
const geometry::Box kBox{0, 0, kS, kS};

struct Maps {
    Tensor pts3d{{kS, kS, 3}}, conf{{kS, kS}};
};

Maps make_maps(bool present) {
    std::mt19937 rng(3);
    std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
    std::normal_distribution<double> noise(0.0, 0.5);
    Maps m;
    for (float& c : m.conf.values()) c = 1.8f;
    cv::Matx33d R;
    cv::Rodrigues(cv::Vec3d(0.3, -0.5, 0.2), R);
    const cv::Vec3d t(0.02, -0.01, 0.9), normal = R * cv::Vec3d(0, 0, 1);
    for (int v = 0; v < kS; ++v)
        for (int u = 0; u < kS; ++u) {
            float* p = m.pts3d.data() + (v * kS + u) * 3;
            if (!present || uni(rng) < -0.6f) {  // no object, or one of the 20 % outliers
                for (int k = 0; k < 3; ++k) p[k] = 0.2f * uni(rng);
                continue;
            }
            const cv::Vec3d d((u + noise(rng) - kK.cx) / kK.fx, (v + noise(rng) - kK.cy) / kK.fy, 1.0);
            const cv::Vec3d X = R.t() * (normal.dot(t) / normal.dot(d) * d - t);  // on the plane z = 0
            for (int k = 0; k < 3; ++k) p[k] = float(X[k]);
        }
    return m;
}

geometry::PoseParams params() {
    geometry::PoseParams p;
    p.conf_threshold = 1.2;
    return p;
}

// Arg: 1 = the object is there, 0 = it is not.
void BM_Pnp(benchmark::State& state) {
    const Maps m = make_maps(state.range(0) != 0);
    geometry::PoseResult r;
    for (auto _ : state) benchmark::DoNotOptimize(r = geometry::estimate_pose(m.pts3d, m.conf, kBox, kK, params()));
    state.counters["ok"] = r.ok;
    state.counters["hypotheses"] = r.hypotheses;
    state.counters["projections"] = double(r.projections);
}

// The call estimate_pose made before its own RANSAC, on the same correspondences.
void BM_PnpOpenCv(benchmark::State& state) {
    const Maps m = make_maps(state.range(0) != 0);
    std::vector<cv::Point3f> obj;
    std::vector<cv::Point2f> img;
    for (int i = 0; i < kS * kS; ++i) {
        const float* p = m.pts3d.data() + 3 * i;
        obj.emplace_back(p[0], p[1], p[2]);
        img.emplace_back(float(i % kS), float(i / kS));
    }
    const cv::Matx33d K(kK.fx, 0, kK.cx, 0, kK.fy, kK.cy, 0, 0, 1);
    const geometry::PoseParams p = params();
    for (auto _ : state) {
        cv::Mat rvec, tvec;
        std::vector<int> inliers;
        benchmark::DoNotOptimize(cv::solvePnPRansac(obj, img, K, cv::noArray(), rvec, tvec, false,
                                                    p.ransac_iterations, float(p.reprojection_error),
                                                    p.ransac_confidence, inliers, cv::SOLVEPNP_SQPNP));
    }
}

}  // namespace

BENCHMARK(BM_Pnp)->Arg(1)->Arg(0)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_PnpOpenCv)->Arg(1)->Arg(0)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace nemo::bench
