#include "geometry/icp.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "core/error.hpp"

namespace nemo::geometry {

namespace {

using Vec3 = Eigen::Vector3d;

struct Target {
    std::vector<Vec3> point, normal;  // per pixel; normal zero = no target there
    int count = 0;
};

// Back-projected depth pixels inside the mask, with normals by PCA over a window of valid
// neighbours on the same surface (depth within 3 % of the centre's: no edge crossing).
Target make_target(const Tensor& depth, const Tensor& mask, const Intrinsics& K, int radius) {
    const int H = int(depth.size(0)), W = int(depth.size(1));
    const float* z = depth.data();
    const auto valid = [&](int i) { return std::isfinite(z[i]) && z[i] > 0; };
    const auto back = [&](int x, int y) {
        const double d = z[y * W + x];
        return Vec3((x - K.cx) / K.fx * d, (y - K.cy) / K.fy * d, d);
    };
    Target t;
    t.point.assign(size_t(H) * W, Vec3::Zero());
    t.normal.assign(size_t(H) * W, Vec3::Zero());
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
            const int i = y * W + x;
            if (!(mask.data()[i] > 0.5f) || !valid(i)) continue;
            const Vec3 c = back(x, y);
            Vec3 mean = Vec3::Zero();
            Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
            int n = 0;
            for (int dy = -radius; dy <= radius; ++dy)
                for (int dx = -radius; dx <= radius; ++dx) {
                    const int xx = x + dx, yy = y + dy;
                    if (xx < 0 || yy < 0 || xx >= W || yy >= H) continue;
                    const int j = yy * W + xx;
                    if (!valid(j) || std::abs(z[j] - z[i]) > 0.03 * z[i]) continue;
                    const Vec3 p = back(xx, yy);
                    mean += p;
                    cov += p * p.transpose();
                    ++n;
                }
            if (n < 6) continue;
            mean /= n;
            cov = cov / n - mean * mean.transpose();
            Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
            Vec3 nrm = es.eigenvectors().col(0);
            if (nrm.dot(c) > 0) nrm = -nrm;  // towards the camera
            t.point[i] = c;
            t.normal[i] = nrm;
            ++t.count;
        }
    return t;
}

struct Pair {
    Vec3 p, q, n;
};

// Source points under (s, R, t) that project onto a target pixel. With `visible_only`, a
// coarse z-buffer keeps the front-most points of each cell (cells hold about 6 points).
std::vector<Pair> associate(const std::vector<Vec3>& src, bool visible_only, double s,
                            const Eigen::Matrix3d& R, const Vec3& t, const Target& tg,
                            const Intrinsics& K, int H, int W) {
    std::vector<Vec3> p(src.size());
    std::vector<Eigen::Vector2d> uv(src.size());
    std::vector<char> keep(src.size(), 0);
    double u0 = 1e300, u1 = -1e300, v0 = 1e300, v1 = -1e300, zlo = 1e300, zhi = -1e300;
    for (size_t i = 0; i < src.size(); ++i) {
        p[i] = s * (R * src[i]) + t;
        if (!(p[i].z() > 0)) continue;
        uv[i] = {K.fx * p[i].x() / p[i].z() + K.cx, K.fy * p[i].y() / p[i].z() + K.cy};
        keep[i] = 1;
        u0 = std::min(u0, uv[i].x()), u1 = std::max(u1, uv[i].x());
        v0 = std::min(v0, uv[i].y()), v1 = std::max(v1, uv[i].y());
        zlo = std::min(zlo, p[i].z()), zhi = std::max(zhi, p[i].z());
    }
    if (visible_only && u1 > u0) {
        const double cell = std::max(1.0, std::sqrt((u1 - u0 + 1) * (v1 - v0 + 1) * 6.0 / double(src.size())));
        const int cw = int((u1 - u0) / cell) + 1, ch = int((v1 - v0) / cell) + 1;
        std::vector<double> zmin(size_t(cw) * ch, 1e300);
        const auto cell_of = [&](size_t i) {
            return size_t(int((uv[i].y() - v0) / cell)) * cw + size_t(int((uv[i].x() - u0) / cell));
        };
        for (size_t i = 0; i < src.size(); ++i)
            if (keep[i]) zmin[cell_of(i)] = std::min(zmin[cell_of(i)], p[i].z());
        const double tol = 0.1 * (zhi - zlo);
        for (size_t i = 0; i < src.size(); ++i)
            if (keep[i] && p[i].z() > zmin[cell_of(i)] + tol) keep[i] = 0;
    }
    std::vector<Pair> out;
    for (size_t i = 0; i < src.size(); ++i) {
        if (!keep[i]) continue;
        const int x = int(std::lround(uv[i].x())), y = int(std::lround(uv[i].y()));
        if (x < 0 || y < 0 || x >= W || y >= H) continue;
        const size_t j = size_t(y) * W + x;
        if (tg.normal[j].isZero()) continue;
        out.push_back({p[i], tg.point[j], tg.normal[j]});
    }
    return out;
}

// Tukey cut-off from the residuals' own spread: 4.685 robust sigmas of |r| about zero (not
// about their median: a PnP pose off in distance has residuals that agree on a large value,
// and those are the signal), never below `floor`.
double cutoff(const std::vector<double>& r, double floor) {
    std::vector<double> a(r.size());
    for (size_t i = 0; i < r.size(); ++i) a[i] = std::abs(r[i]);
    std::nth_element(a.begin(), a.begin() + std::ptrdiff_t(a.size() / 2), a.end());
    return std::max(4.685 * 1.4826 * a[a.size() / 2], floor);
}

}  // namespace

Tensor pointmap_source(const Tensor& pts3d, const Tensor& conf, double threshold, double scale) {
    NEMO_CHECK(pts3d.dim() == 3 && pts3d.size(2) == 3 && conf.dim() == 2 &&
                   conf.size(0) == pts3d.size(0) && conf.size(1) == pts3d.size(1),
               "pointmap_source: pts3d [S, S, 3] and conf [S, S] needed, got ", pts3d.shape_str(),
               " and ", conf.shape_str());
    const int H = int(conf.size(0)), W = int(conf.size(1));
    const float th = float(threshold);  // float, as estimate_pose compares
    const auto ok = [&](int x, int y) { return x >= 0 && y >= 0 && x < W && y < H && conf.data()[y * W + x] > th; };
    std::vector<float> v, nb;
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
            if (!ok(x, y)) continue;
            for (int c = 0; c < 3; ++c) {
                nb.clear();
                for (int dy = -1; dy <= 1; ++dy)
                    for (int dx = -1; dx <= 1; ++dx)
                        if (ok(x + dx, y + dy)) nb.push_back(pts3d.data()[3 * ((y + dy) * W + x + dx) + c]);
                if (nb.size() < 5) break;
                std::nth_element(nb.begin(), nb.begin() + std::ptrdiff_t(nb.size() / 2), nb.end());
                v.push_back(float(nb[nb.size() / 2] * scale));
            }
            v.resize(v.size() / 3 * 3);  // drop a pixel whose neighbourhood was too thin
        }
    Tensor out = Tensor::empty({int64_t(v.size() / 3), 3});
    std::copy(v.begin(), v.end(), out.data());
    return out;
}

Tensor crop_mask_to_image(const Tensor& crop_mask, const Box& box, int height, int width) {
    NEMO_CHECK(crop_mask.dim() == 2 && crop_mask.size(0) == crop_mask.size(1) && height > 0 && width > 0,
               "crop_mask_to_image: mask must be [S, S], got ", crop_mask.shape_str());
    const int S = int(crop_mask.size(0));
    const CropMapping m = crop_mapping(box, S, Intrinsics{1, 1, 0, 0});
    Tensor out = Tensor::empty({height, width});
    std::fill(out.values().begin(), out.values().end(), 0.0f);
    for (int y = 0; y < height; ++y)
        for (int x = 0; x < width; ++x) {
            // crop pixel u sits at image x = (u + u_offset) / scale (pose.hpp)
            const long u = std::lround(x * m.scale - m.u_offset), v = std::lround(y * m.scale - m.v_offset);
            if (u >= 0 && v >= 0 && u < S && v < S) out.data()[y * width + x] = crop_mask.data()[v * S + u];
        }
    return out;
}

IcpResult refine_pose_icp(const Tensor& source, bool visible_only, const Pose4& initial,
                          const Tensor& depth, const Tensor& mask, const Intrinsics& K,
                          const IcpParams& params) {
    NEMO_CHECK(source.dim() == 2 && source.size(1) == 3, "ICP: source points must be [n, 3], got ",
               source.shape_str());
    NEMO_CHECK(depth.dim() == 2 && mask.dim() == 2 && depth.size(0) == mask.size(0) &&
                   depth.size(1) == mask.size(1),
               "ICP: depth and mask must be the same [H, W], got ", depth.shape_str(), " and ",
               mask.shape_str());
    NEMO_CHECK(params.max_iterations >= 1 && params.min_correspondences >= 7 &&
                   params.max_scale_change > 1 && params.normal_radius >= 1,
               "ICP: need max_iterations >= 1, min_correspondences >= 7, max_scale_change > 1, "
               "normal_radius >= 1");
    const int H = int(depth.size(0)), W = int(depth.size(1));
    IcpResult res;
    res.T = initial;
    const Target tg = make_target(depth, mask, K, params.normal_radius);
    res.target_points = tg.count;
    if (tg.count < params.min_correspondences) {
        res.reason = tg.count == 0 ? "no depth inside the predicted mask"
                                   : "too little depth inside the predicted mask (" +
                                         std::to_string(tg.count) + " pixels with a surface normal)";
        return res;
    }
    std::vector<Vec3> src(size_t(source.size(0)));
    for (size_t i = 0; i < src.size(); ++i)
        src[i] = Vec3(source.data()[3 * i], source.data()[3 * i + 1], source.data()[3 * i + 2]);

    double s = 1;
    Eigen::Matrix3d R;
    Vec3 t;
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) R(i, j) = initial[i * 4 + j];
        t[i] = initial[i * 4 + 3];
    }
    const int dof = params.estimate_scale ? 7 : 6;
    std::vector<Pair> pairs;
    std::vector<double> r;
    double cut = 0;
    // Residuals and their cut-off at the current pose; false when too few pairs remain.
    const auto evaluate = [&]() {
        pairs = associate(src, visible_only, s, R, t, tg, K, H, W);
        res.correspondences = int(pairs.size());
        if (res.correspondences < params.min_correspondences) return false;
        r.resize(pairs.size());
        std::vector<double> zs;
        for (size_t i = 0; i < pairs.size(); ++i) {
            r[i] = pairs[i].n.dot(pairs[i].p - pairs[i].q);
            zs.push_back(pairs[i].q.z());
        }
        std::nth_element(zs.begin(), zs.begin() + std::ptrdiff_t(zs.size() / 2), zs.end());
        cut = cutoff(r, 1e-4 * zs[zs.size() / 2]);  // 0.1 mm at 1 m: below any sensor's noise
        return true;
    };
    for (res.iterations = 0; res.iterations < params.max_iterations; ++res.iterations) {
        if (!evaluate()) break;
        Vec3 m = Vec3::Zero();
        double wsum = 0;
        std::vector<double> w(pairs.size());
        for (size_t i = 0; i < pairs.size(); ++i) {
            const double u = r[i] / cut;
            w[i] = std::abs(u) < 1 ? (1 - u * u) * (1 - u * u) : 0;
            m += w[i] * pairs[i].p;
            wsum += w[i];
        }
        if (wsum <= 0) break;
        m /= wsum;
        // Linearised about the weighted centroid m: p -> m + e^sigma R(omega) (p - m) + tau.
        Eigen::Matrix<double, 7, 7> A = Eigen::Matrix<double, 7, 7>::Zero();
        Eigen::Matrix<double, 7, 1> b = Eigen::Matrix<double, 7, 1>::Zero();
        for (size_t i = 0; i < pairs.size(); ++i) {
            if (w[i] == 0) continue;
            const Vec3 d = pairs[i].p - m;
            Eigen::Matrix<double, 7, 1> J;
            J << d.cross(pairs[i].n), pairs[i].n, pairs[i].n.dot(d);
            A += w[i] * J * J.transpose();
            b += w[i] * J * r[i];
        }
        const Eigen::MatrixXd Ad = A.topLeftCorner(dof, dof);
        const Eigen::VectorXd x = -(Ad + 1e-12 * Ad.trace() * Eigen::MatrixXd::Identity(dof, dof))
                                       .ldlt()
                                       .solve(b.head(dof));
        const Vec3 omega = x.head<3>(), tau = x.segment<3>(3);
        const double sigma = params.estimate_scale ? x[6] : 0;
        if (!x.allFinite()) break;
        const double angle = omega.norm();
        const Eigen::Matrix3d dR =
            angle > 0 ? Eigen::AngleAxisd(angle, omega / angle).toRotationMatrix() : Eigen::Matrix3d::Identity();
        const double es = std::exp(sigma);
        s *= es;
        R = dR * R;
        t = m + es * (dR * (t - m)) + tau;
        if (angle < 1e-4 && tau.norm() < 1e-4 * m.norm() && std::abs(sigma) < 1e-4) {  // IRLS jitters below
            ++res.iterations;
            break;
        }
    }
    if (!evaluate()) {
        res.reason = "too few source points meet the depth (" + std::to_string(res.correspondences) +
                     " < " + std::to_string(params.min_correspondences) + ")";
        return res;
    }
    double sq = 0;
    for (double v : r)
        if (std::abs(v) < cut) {
            ++res.inliers;
            sq += v * v;
        }
    res.inlier_rmse = res.inliers ? std::sqrt(sq / res.inliers) : 0;
    char why[160];
    const double fraction = double(res.inliers) / double(res.correspondences);
    if (!(s < params.max_scale_change && s > 1 / params.max_scale_change) || !R.allFinite() ||
        !t.allFinite()) {
        std::snprintf(why, sizeof why, "inconsistent with the depth: the fit would scale the object by %.3g", s);
        res.reason = why;
        return res;
    }
    if (fraction < params.min_inlier_fraction) {
        std::snprintf(why, sizeof why,
                      "inconsistent with the depth: %.0f %% of the correspondences agree (< %.0f %%)",
                      100 * fraction, 100 * params.min_inlier_fraction);
        res.reason = why;
        return res;
    }
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) res.T[i * 4 + j] = R(i, j);
        res.T[i * 4 + 3] = t[i];
    }
    res.T[12] = res.T[13] = res.T[14] = 0;
    res.T[15] = 1;
    res.scale = s;
    res.ok = true;
    return res;
}

IcpResult refine_crop_pose(const PoseResult& pnp, const DecodedMaps& maps, const Box& box,
                           const Intrinsics& K, const Tensor& depth, IcpSource source,
                           const Tensor& nemo_points, const PoseParams& pose,
                           const IcpParams& params) {
    if (!pnp.ok) {
        IcpResult r;
        r.T = pnp.T;
        r.reason = "no PnP pose to refine";
        return r;
    }
    NEMO_CHECK(depth.dim() == 2, "ICP: depth must be [H, W], got ", depth.shape_str());
    const Tensor mask = crop_mask_to_image(maps.mask, box, int(depth.size(0)), int(depth.size(1)));
    if (source == IcpSource::pointmap)
        return refine_pose_icp(pointmap_source(maps.pts3d, maps.conf, pose.conf_threshold, pose.nemo_scale),
                               false, pnp.T, depth, mask, K, params);
    NEMO_CHECK(nemo_points.dim() == 2 && nemo_points.size(1) == 3,
               "ICP: the NeMO's surface points must be [n, 3], got ", nemo_points.shape_str());
    Tensor src = nemo_points.clone();
    for (float& v : src.values()) v = float(v * pose.nemo_scale);
    return refine_pose_icp(src, true, pnp.T, depth, mask, K, params);
}

}  // namespace nemo::geometry
