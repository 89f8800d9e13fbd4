// Reconstruction: fused coloured cloud and camera poses from decoded views; PLY written in
// both formats and re-read by the mesh reader (geometry/mesh.hpp), bit-identical.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>

#include <opencv2/calib3d.hpp>

#include "core/error.hpp"
#include "geometry/mesh.hpp"
#include "geometry/reconstruct.hpp"

using namespace nemo;
using namespace nemo::geometry;
namespace fs = std::filesystem;

namespace {

fs::path scratch_dir(const std::string& name) {
    fs::path d = fs::path(NEMO_BUILD_DIR) / "test_reconstruct.scratch" / name;
    fs::remove_all(d);
    fs::create_directories(d);
    return d;
}

PointCloud random_cloud(size_t n, uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> uni(-3.0f, 3.0f);
    PointCloud c;
    for (size_t i = 0; i < n; ++i) {
        for (int k = 0; k < 3; ++k) c.xyz.push_back(uni(rng));
        for (int k = 0; k < 3; ++k) c.rgb.push_back(uint8_t(rng() & 0xff));
    }
    // values that a lossy text format would break
    c.xyz[0] = 1e-40f;  // subnormal
    c.xyz[1] = -0.0f;
    c.xyz[2] = 3.4028235e38f;
    c.xyz[3] = 0.1f;
    c.xyz[4] = -1.17549435e-38f;
    c.rgb[0] = 0;
    c.rgb[1] = 255;
    return c;
}

bool identical(const PointCloud& a, const PointCloud& b) {
    return a.xyz.size() == b.xyz.size() && a.rgb == b.rgb &&
           std::memcmp(a.xyz.data(), b.xyz.data(), a.xyz.size() * sizeof(float)) == 0;
}

// A PLY file as the project's one PLY reader sees it (read_mesh), as a cloud.
PointCloud read_cloud(const fs::path& p) {
    const Mesh m = read_mesh(p.string(), MeshContent::points);
    REQUIRE(m.colors.size() == m.vertices.size());
    REQUIRE(m.triangles.empty());
    PointCloud c;
    for (size_t i = 0; i < m.vertices.size(); ++i)
        for (int k = 0; k < 3; ++k) {
            c.xyz.push_back(float(m.vertices[i][size_t(k)]));  // floats read exactly as doubles
            c.rgb.push_back(m.colors[i][size_t(k)]);
        }
    return c;
}

std::string slurp(const fs::path& p) {
    std::ifstream f(p, std::ios::binary);
    return {std::istreambuf_iterator<char>(f), {}};
}

}  // namespace

TEST_CASE("reconstruct: PLY binary and ASCII round-trip bit for bit", "[geometry]") {
    const fs::path dir = scratch_dir("roundtrip");
    const PointCloud c = random_cloud(1000, 5);
    for (PlyFormat fmt : {PlyFormat::binary_little_endian, PlyFormat::ascii}) {
        const fs::path p = dir / (fmt == PlyFormat::ascii ? "a.ply" : "b.ply");
        write_ply(p.string(), c, fmt);
        REQUIRE(identical(read_cloud(p), c));
    }
    const std::string bin = slurp(dir / "b.ply");
    const std::string header =
        "ply\nformat binary_little_endian 1.0\ncomment nemo.cpp point cloud (NeMO frame)\n"
        "element vertex 1000\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
    REQUIRE(bin.substr(0, header.size()) == header);
    REQUIRE(bin.size() == header.size() + 1000 * 15);
    // little endian on disk: 0.1f = 0x3dcccccd, vertex 1's x
    const unsigned char* v1 = reinterpret_cast<const unsigned char*>(bin.data()) + header.size() + 15;
    REQUIRE(v1[0] == 0xcd);
    REQUIRE(v1[3] == 0x3d);
    REQUIRE(slurp(dir / "a.ply").find("format ascii 1.0\n") != std::string::npos);
    // nothing but the two files: the temporaries were renamed away
    REQUIRE(std::distance(fs::directory_iterator(dir), fs::directory_iterator()) == 2);

    // overwriting an existing file works and an empty cloud is valid
    write_ply((dir / "b.ply").string(), PointCloud{});
    REQUIRE(read_cloud(dir / "b.ply").size() == 0);
}

// Malformed PLY files in general are test_mesh's; here a cut write_ply file.
TEST_CASE("reconstruct: bad clouds and cut PLY files are errors", "[geometry]") {
    const fs::path dir = scratch_dir("malformed");
    const PointCloud c = random_cloud(10, 6);
    write_ply((dir / "ok.ply").string(), c);
    const std::string good = slurp(dir / "ok.ply");
    std::ofstream((dir / "short.ply").string(), std::ios::binary)
        << good.substr(0, good.size() - 7);
    REQUIRE_THROWS_WITH(read_cloud(dir / "short.ply"), Catch::Contains("ends inside the data"));
    PointCloud ragged = c;
    ragged.rgb.pop_back();
    REQUIRE_THROWS_WITH(write_ply((dir / "r.ply").string(), ragged),
                        Catch::Contains("whole points"));
    REQUIRE_THROWS_WITH(write_ply((dir / "no-such-dir" / "r.ply").string(), c),
                        Catch::Contains("cannot create"));
}

namespace {

// A view of a curved surface seen from a known object-to-camera pose (R, t): crop pixel
// (u, v) is image point (x0 + u / s, y0 + v / s), the ray's depth varies smoothly with the
// pixel; pts3d is the hit point in the object frame / nemo_scale. conf is 1.5 in a disk,
// 0 elsewhere. The crop colour encodes the pixel position.
ReconstructView render_view(const cv::Vec3d& rvec, const cv::Vec3d& t, double nemo_scale,
                            int disk_radius) {
    const int S = 64;
    ReconstructView v{{Tensor({S, S, 3}), Tensor({S, S}), Tensor({S, S}), Tensor({S, S})},
                      Tensor({S, S, 3}),
                      {100, 80, 228, 208},
                      {500, 510, 160, 120}};
    cv::Matx33d R;
    cv::Rodrigues(rvec, R);
    const double s = S / v.box.width();
    for (int y = 0; y < S; ++y)
        for (int x = 0; x < S; ++x) {
            const int i = y * S + x;
            const cv::Vec3d d((v.box.x0 + x / s - v.K.cx) / v.K.fx,
                              (v.box.y0 + y / s - v.K.cy) / v.K.fy, 1.0);
            const double depth = t[2] + 0.05 * std::sin(x * 0.1) + 0.03 * (y / double(S));
            const cv::Vec3d X = R.t() * (depth * d - t) / nemo_scale;
            for (int k = 0; k < 3; ++k) v.maps.pts3d.data()[3 * i + k] = float(X[k]);
            const bool in = (x - 32) * (x - 32) + (y - 32) * (y - 32) < disk_radius * disk_radius;
            v.maps.conf.data()[i] = in ? 1.5f : 0.0f;
            v.crop.data()[3 * i] = x / float(S - 1);
            v.crop.data()[3 * i + 1] = y / float(S - 1);
            v.crop.data()[3 * i + 2] = 0.25f;
        }
    return v;
}

}  // namespace

TEST_CASE("reconstruct: fused cloud and camera poses from decoded views", "[geometry]") {
    const double scale = 0.5;
    const cv::Vec3d r0(0.1, 0.2, -0.1), t0(0.02, -0.01, 0.8);
    const cv::Vec3d r1(-0.3, 0.5, 0.2), t1(-0.03, 0.02, 0.9);
    std::vector<ReconstructView> views{render_view(r0, t0, scale, 28), render_view(r1, t1, scale, 28),
                                       render_view(r1, t1, scale, 5)};  // too few points
    PoseParams p;
    p.conf_threshold = 1.2;
    p.nemo_scale = scale;
    const Reconstruction rec = reconstruct(views, p);
    REQUIRE(rec.views.size() == 3);

    int disk = 0, small = 0;
    for (int y = 0; y < 64; ++y)
        for (int x = 0; x < 64; ++x) {
            const int d2 = (x - 32) * (x - 32) + (y - 32) * (y - 32);
            disk += d2 < 28 * 28;
            small += d2 < 25;
        }
    REQUIRE(rec.views[0].points == disk);
    REQUIRE(rec.views[1].points == disk);
    REQUIRE(rec.views[2].points == small);
    REQUIRE(rec.cloud.size() == size_t(2 * disk + small));
    REQUIRE(rec.cloud.rgb.size() == rec.cloud.xyz.size());

    // first point of view 0 is the first confident pixel in row-major order: row 5
    // ((y - 32)^2 = 729 leaves (x - 32)^2 < 55), column 25
    const float* p0 = views[0].maps.pts3d.data() + 3 * (5 * 64 + 25);
    for (int k = 0; k < 3; ++k) REQUIRE(rec.cloud.xyz[k] == float(p0[k] * scale));
    REQUIRE(int(rec.cloud.rgb[0]) == int(std::lround(25 / 63.0f * 255.0f)));
    REQUIRE(int(rec.cloud.rgb[1]) == int(std::lround(5 / 63.0f * 255.0f)));
    REQUIRE(int(rec.cloud.rgb[2]) == 64);  // round(0.25 * 255) = round(63.75)

    // cameras: centre of camera i in the object frame is -R_i^T t_i
    for (int vi = 0; vi < 2; ++vi) {
        const ViewPose& vp = rec.views[vi];
        INFO("view " << vi << ": " << vp.pose.reason);
        REQUIRE(vp.pose.ok);
        cv::Matx33d R;
        cv::Rodrigues(vi == 0 ? r0 : r1, R);
        const cv::Vec3d c = -(R.t() * (vi == 0 ? t0 : t1));
        for (int k = 0; k < 3; ++k)
            REQUIRE(vp.camera_to_object[k * 4 + 3] == Approx(c[k]).margin(1e-6));
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                REQUIRE(vp.camera_to_object[i * 4 + j] == Approx(R(j, i)).margin(1e-6));
    }
    REQUIRE_FALSE(rec.views[2].pose.ok);
    REQUIRE(rec.views[2].pose.reason == "too few confident points (" + std::to_string(small) +
                                            " < 256)");
    REQUIRE(rec.views[2].camera_to_object[3] == 0.0);

    // the cloud survives the trip through a file
    const fs::path dir = scratch_dir("fused");
    write_ply((dir / "cloud.ply").string(), rec.cloud);
    REQUIRE(identical(read_cloud(dir / "cloud.ply"), rec.cloud));

    views[1].crop = Tensor({32, 32, 3});
    REQUIRE_THROWS_WITH(reconstruct(views, p), Catch::Contains("view 1: crop must be [64, 64, 3]"));
}
