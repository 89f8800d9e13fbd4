#include "geometry/reconstruct.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <unistd.h>

#include "core/error.hpp"

namespace nemo::geometry {

Reconstruction reconstruct(const std::vector<ReconstructView>& views, const PoseParams& params) {
    Reconstruction out;
    for (size_t vi = 0; vi < views.size(); ++vi) {
        const ReconstructView& v = views[vi];
        const Tensor& pts = v.maps.pts3d;
        const Tensor& conf = v.maps.conf;
        NEMO_CHECK(pts.dim() == 3 && pts.size(0) == pts.size(1) && pts.size(2) == 3,
                   "reconstruct: view ", vi, ": pts3d must be [S, S, 3], got ", pts.shape_str());
        const int64_t S = pts.size(0);
        NEMO_CHECK(v.crop.dim() == 3 && v.crop.size(0) == S && v.crop.size(1) == S &&
                       v.crop.size(2) == 3,
                   "reconstruct: view ", vi, ": crop must be [", S, ", ", S, ", 3] like pts3d, got ",
                   v.crop.shape_str());
        ViewPose vp;
        vp.pose = estimate_pose(pts, conf, v.box, v.K, params);  // also checks conf's shape
        if (vp.pose.ok) vp.camera_to_object = invert_rigid(vp.pose.T);
        const float* p = pts.data();
        const float* c = conf.data();
        const float* rgb = v.crop.data();
        const float threshold = float(params.conf_threshold);  // as in estimate_pose
        for (int64_t i = 0; i < S * S; ++i) {
            if (!(c[i] > threshold)) continue;
            const float x = float(p[3 * i] * params.nemo_scale),
                        y = float(p[3 * i + 1] * params.nemo_scale),
                        z = float(p[3 * i + 2] * params.nemo_scale);
            if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) continue;
            out.cloud.xyz.insert(out.cloud.xyz.end(), {x, y, z});
            for (int k = 0; k < 3; ++k) {
                const float col = rgb[3 * i + k];
                const float clamped = std::isfinite(col) ? std::clamp(col, 0.0f, 1.0f) : 0.0f;
                out.cloud.rgb.push_back(uint8_t(std::lround(clamped * 255.0f)));
            }
            ++vp.points;
        }
        out.views.push_back(vp);
    }
    return out;
}

namespace {

void put_f32_le(std::string& buf, float f) {
    const uint32_t u = std::bit_cast<uint32_t>(f);
    for (int b = 0; b < 4; ++b) buf.push_back(char((u >> (8 * b)) & 0xff));
}

const char* kProperties[] = {"property float x",   "property float y",     "property float z",
                             "property uchar red", "property uchar green", "property uchar blue"};

}  // namespace

void write_ply(const std::string& path, const PointCloud& cloud, PlyFormat format) {
    NEMO_CHECK(cloud.xyz.size() % 3 == 0 && cloud.rgb.size() == cloud.xyz.size(),
               "write_ply ", path, ": ", cloud.xyz.size(), " coordinates and ", cloud.rgb.size(),
               " colour values do not make whole points");
    const size_t n = cloud.size();
    std::string data;
    data += "ply\nformat ";
    data += format == PlyFormat::ascii ? "ascii" : "binary_little_endian";
    data += " 1.0\ncomment nemo.cpp point cloud (NeMO frame)\nelement vertex " +
            std::to_string(n) + "\n";
    for (const char* p : kProperties) data += std::string(p) + "\n";
    data += "end_header\n";
    if (format == PlyFormat::ascii) {
        char line[128];
        for (size_t i = 0; i < n; ++i) {
            // %.9g round-trips every float exactly
            const int len = std::snprintf(line, sizeof line, "%.9g %.9g %.9g %u %u %u\n",
                                          double(cloud.xyz[3 * i]), double(cloud.xyz[3 * i + 1]),
                                          double(cloud.xyz[3 * i + 2]), unsigned(cloud.rgb[3 * i]),
                                          unsigned(cloud.rgb[3 * i + 1]),
                                          unsigned(cloud.rgb[3 * i + 2]));
            data.append(line, size_t(len));
        }
    } else {
        data.reserve(data.size() + n * 15);
        for (size_t i = 0; i < n; ++i) {
            for (int k = 0; k < 3; ++k) put_f32_le(data, cloud.xyz[3 * i + k]);
            for (int k = 0; k < 3; ++k) data.push_back(char(cloud.rgb[3 * i + k]));
        }
    }

    const std::string tmp = path + ".tmp." + std::to_string(::getpid());
    {
        std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
        NEMO_CHECK(f.good(), "write_ply: cannot create ", tmp);
        f.write(data.data(), std::streamsize(data.size()));
        f.close();
        if (!f) {
            std::error_code ec;
            std::filesystem::remove(tmp, ec);
            fail("write_ply: failed writing ", tmp);
        }
    }
    std::error_code ec;
    std::filesystem::rename(tmp, path, ec);
    if (ec) {
        std::filesystem::remove(tmp, ec);
        fail("write_ply: cannot rename ", tmp, " to ", path);
    }
}

}  // namespace nemo::geometry
