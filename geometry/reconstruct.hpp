#pragma once
// Surface reconstruction from several decoded views: the confident pointmap pixels of every
// view, coloured by the query crop they were decoded from, fused into one point cloud in
// the NeMO frame, plus each view's camera pose from PnP (section 8). Written as PLY
// (x, y, z float; red, green, blue uchar), which MeshLab and Open3D read.
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "core/tensor.hpp"
#include "geometry/pose.hpp"

namespace nemo::geometry {

struct PointCloud {
    std::vector<float> xyz;    // [n * 3]
    std::vector<uint8_t> rgb;  // [n * 3]
    size_t size() const { return xyz.size() / 3; }
};

// One decoded view: its maps, the S x S RGB crop in [0, 1] that was decoded (the colour
// source, before normalisation), and the square box and intrinsics it was cut with.
struct ReconstructView {
    DecodedMaps maps;
    Tensor crop;  // [S, S, 3]
    Box box;
    Intrinsics K;
};

struct ViewPose {
    PoseResult pose;                     // object-to-camera (see pose.hpp)
    Pose4 camera_to_object{1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    int points = 0;                      // points this view added to the cloud
};

struct Reconstruction {
    PointCloud cloud;
    std::vector<ViewPose> views;
};

// Points are pts3d * params.nemo_scale of the pixels with conf > params.conf_threshold
// (the NeMO frame itself at the default scale 1), view by view in row-major pixel order;
// pixels with non-finite values are skipped (that view's pose then reports them). A view
// whose PnP fails still adds its points: they are in the NeMO frame regardless of pose.
// Colour = round(255 * clamp(crop, 0, 1)).
Reconstruction reconstruct(const std::vector<ReconstructView>& views,
                           const PoseParams& params = {});

enum class PlyFormat { binary_little_endian, ascii };

// Writes atomically (a temporary file in the same directory, then rename). The file reads
// back with read_mesh(path, MeshContent::points) (geometry/mesh.hpp), colours included.
void write_ply(const std::string& path, const PointCloud& cloud,
               PlyFormat format = PlyFormat::binary_little_endian);

}  // namespace nemo::geometry
