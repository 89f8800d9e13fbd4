#pragma once
// Triangle meshes (CAD models) for encoding: reading, area-uniform surface sampling, and the
// NeMO frame of an anchor template seen from a known pose. Plain C++ (no OpenCV), so it
// could move below geometry/ if the network core ever needs it.
//
// The NeMO frame of an anchor (the training's "initial NeMO space", docs/training.md and
// tests/reference/train/train.py nemo_frame): origin at the mean of the anchor's visible
// surface points in the anchor camera frame, axes of the anchor camera (OpenCV: x right,
// y down, z forward), scale so that those points reach 1/3 in max-norm. The mean is over
// the visible surface as the image samples it (uniform over the image plane), so here the
// mesh is rendered into a z-buffer over its projection and the hits are averaged.
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "geometry/pose.hpp"

namespace nemo::geometry {

struct Mesh {
    std::vector<std::array<double, 3>> vertices;
    std::vector<std::array<int, 3>> triangles;  // polygons are split into fans
    // One per vertex where a PLY vertex has uchar red, green and blue; empty otherwise.
    std::vector<std::array<uint8_t, 3>> colors;
};

// What a file must hold: a surface (faces; a point cloud is an error, there is nothing to
// sample), or any vertices (a point cloud, such as geometry::write_ply's).
enum class MeshContent { surface, points };

// PLY (ascii, binary_little_endian, binary_big_endian; BOP's models, write_ply's clouds) or
// OBJ (v and f lines) by extension. Throws nemo::Error naming the file and the problem.
Mesh read_mesh(const std::string& path, MeshContent need = MeshContent::surface);
// As read_mesh, from the file's bytes (`ply`: PLY, else OBJ); `path` names them in errors.
Mesh parse_mesh(const std::string& data, bool ply, const std::string& path,
                MeshContent need = MeshContent::surface);

// n points area-uniformly on the surface (a triangle by area, then uniform barycentric
// coordinates), seeded: the same seed gives the same points. Needs a positive total area.
std::vector<std::array<double, 3>> sample_surface(const Mesh& mesh, int n, uint64_t seed);

// p_nemo = scale * R * p_mesh + t (R row-major).
struct MeshToNemo {
    double scale = 1;
    std::array<double, 9> R{1, 0, 0, 0, 1, 0, 0, 0, 1};
    std::array<double, 3> t{0, 0, 0};
};

// The anchor's NeMO frame for a mesh at the anchor's mesh-to-camera pose (R row-major, t in
// mesh units), from a `resolution`^2 z-buffer over the mesh's projection. Assumes the anchor
// image shows the whole object, unoccluded. Throws if a vertex is not in front of the camera.
MeshToNemo anchor_nemo_frame(const Mesh& mesh, const std::array<double, 9>& R,
                             const std::array<double, 3>& t, int resolution = 256);

// The mesh-to-camera pose from T, the pose of NeMO points times 1 / m.scale (nemo_scale that
// makes NeMO units mesh units): p_cam = R p_nemo / s + t with p_nemo = s Rm p_mesh + tm is
// [R Rm | R tm / s + t], translation in mesh units.
Pose4 mesh_pose(const Pose4& T, const MeshToNemo& m);

}  // namespace nemo::geometry
