// CAD-model points: PLY (ASCII, binary both endians) and OBJ reading, area-uniform surface
// sampling (every point on the surface, the surface filled uniformly), the anchor's NeMO
// frame, the "mesh_to_nemo" metadata, and `nemo encode --mesh ... --anchor-pose ...`.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>

#include "core/error.hpp"
#include "core/timer.hpp"
#include "geometry/mesh.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "test_util.hpp"

using namespace nemo;
using namespace nemo::geometry;
namespace fs = std::filesystem;

namespace {

fs::path scratch() {
    const fs::path d = fs::path(NEMO_BUILD_DIR) / ("test_mesh." + std::to_string(::getpid()));
    fs::create_directories(d);
    return d;
}

// The cube [-1, 1]^3; its +z face is a fan of four triangles of unequal area around the
// off-centre vertex 8 = (0.6, -0.3, 1), the other faces are quads.
const double kV[9][3] = {{-1, -1, -1}, {1, -1, -1}, {1, 1, -1}, {-1, 1, -1}, {-1, -1, 1},
                         {1, -1, 1},   {1, 1, 1},   {-1, 1, 1}, {0.6, -0.3, 1}};
const std::vector<std::vector<int>> kFaces = {{0, 3, 2, 1}, {0, 1, 5, 4}, {1, 2, 6, 5}, {2, 3, 7, 6},
                                              {3, 0, 4, 7}, {8, 4, 5},    {8, 5, 6},    {8, 6, 7},
                                              {8, 7, 4}};

void write_ascii_ply(const fs::path& p) {
    std::ofstream f(p);
    f << "ply\nformat ascii 1.0\ncomment test cube\nelement vertex 9\nproperty float x\nproperty float y\n"
         "property float z\nproperty uchar red\nelement face "
      << kFaces.size() << "\nproperty list uchar int vertex_indices\nend_header\n";
    for (const auto& v : kV) f << v[0] << " " << v[1] << " " << v[2] << " 200\n";
    for (const auto& fc : kFaces) {
        f << fc.size();
        for (int i : fc) f << " " << i;
        f << "\n";
    }
}

template <class T>
void put(std::string& s, T v, bool big) {
    char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    if (big) std::reverse(b, b + sizeof(T));
    s.append(b, sizeof(T));
}

// Binary, with normals (double) before x and an unused list element after the faces.
void write_binary_ply(const fs::path& p, bool big) {
    std::string s = std::string("ply\nformat ") + (big ? "binary_big_endian" : "binary_little_endian") +
                    " 1.0\nelement vertex 9\nproperty double nx\nproperty float x\nproperty float y\n"
                    "property float z\nelement face " + std::to_string(kFaces.size()) +
                    "\nproperty list uchar uint vertex_indices\nproperty short flags\n"
                    "element extra 1\nproperty list ushort float values\nend_header\n";
    for (const auto& v : kV) {
        put<double>(s, 0.5, big);
        for (double c : v) put<float>(s, float(c), big);
    }
    for (const auto& fc : kFaces) {
        put<uint8_t>(s, uint8_t(fc.size()), big);
        for (int i : fc) put<uint32_t>(s, uint32_t(i), big);
        put<int16_t>(s, -3, big);
    }
    put<uint16_t>(s, 2, big);
    put<float>(s, 1.f, big);
    put<float>(s, 2.f, big);
    std::ofstream(p, std::ios::binary) << s;
}

void write_obj(const fs::path& p) {
    std::ofstream f(p);
    f << "# cube\n";
    for (const auto& v : kV) f << "v " << v[0] << " " << v[1] << " " << v[2] << "\n";
    f << "vn 0 0 1\n";
    for (const auto& fc : kFaces) {
        f << "f";
        for (int i : fc) f << " " << i + 1 << "//1";
        f << "\n";
    }
}

double area(const Mesh& m) {
    double a = 0;
    for (const auto& t : m.triangles) {
        const auto &p = m.vertices[size_t(t[0])], &q = m.vertices[size_t(t[1])], &r = m.vertices[size_t(t[2])];
        const double u[3] = {q[0] - p[0], q[1] - p[1], q[2] - p[2]}, v[3] = {r[0] - p[0], r[1] - p[1], r[2] - p[2]};
        a += 0.5 * std::hypot(u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]);
    }
    return a;
}

}  // namespace

TEST_CASE("mesh: PLY (ascii, both binaries) and OBJ read the same cube", "[geometry][mesh]") {
    const fs::path d = scratch();
    write_ascii_ply(d / "a.ply");
    write_binary_ply(d / "le.ply", false);
    write_binary_ply(d / "be.ply", true);
    write_obj(d / "c.obj");
    for (const char* name : {"a.ply", "le.ply", "be.ply", "c.obj"}) {
        INFO(name);
        const Mesh m = read_mesh((d / name).string());
        REQUIRE(m.vertices.size() == 9);
        CHECK(m.triangles.size() == 5 * 2 + 4);  // quads split in two, the fan as it is
        for (int i = 0; i < 9; ++i)
            for (int c = 0; c < 3; ++c) CHECK(m.vertices[size_t(i)][size_t(c)] == Approx(kV[i][c]).epsilon(1e-7));  // float files
        CHECK(area(m) == Approx(24));
    }
    std::ofstream(d / "bad.ply") << "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                    "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                                    "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n";
    CHECK_THROWS_WITH(read_mesh((d / "bad.ply").string()), Catch::Contains("uses vertex 7"));
    std::ofstream(d / "trunc.ply") << "ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\n"
                                      "property float y\nproperty float z\nend_header\n\x01\x02";
    CHECK_THROWS_WITH(read_mesh((d / "trunc.ply").string()), Catch::Contains("more than the file holds"));
    std::ofstream(d / "pts.ply") << "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                                    "property float z\nend_header\n0 0 0\n";
    CHECK_THROWS_WITH(read_mesh((d / "pts.ply").string()), Catch::Contains("no faces"));
    CHECK_THROWS_WITH(read_mesh((d / "x.stl").string()), Catch::Contains(".ply or .obj"));
    CHECK_THROWS_WITH(read_mesh((d / "none.ply").string()), Catch::Contains("cannot open"));
    fs::remove_all(d);
}

TEST_CASE("mesh: PLY vertex colours, and point clouds where asked for", "[geometry][mesh]") {
    const fs::path d = scratch();
    const std::string head = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                             "property float z\nproperty uchar red\nproperty uchar green\n";
    std::ofstream(d / "rgb.ply") << head << "property uchar blue\nend_header\n0 1 2 0 128 255\n3 4 5 7 8 9\n";
    const Mesh m = read_mesh((d / "rgb.ply").string(), MeshContent::points);
    REQUIRE(m.vertices.size() == 2);
    CHECK(m.triangles.empty());
    REQUIRE(m.colors.size() == 2);
    CHECK(m.colors[0] == std::array<uint8_t, 3>{0, 128, 255});
    CHECK(m.colors[1] == std::array<uint8_t, 3>{7, 8, 9});
    CHECK(m.vertices[1] == std::array<double, 3>{3, 4, 5});
    // a point cloud is still no surface by default
    CHECK_THROWS_WITH(read_mesh((d / "rgb.ply").string()), Catch::Contains("no faces"));
    std::ofstream(d / "big.ply") << head << "property uchar blue\nend_header\n0 1 2 0 128 256\n3 4 5 7 8 9\n";
    CHECK_THROWS_WITH(read_mesh((d / "big.ply").string(), MeshContent::points),
                      Catch::Contains("vertex 0: colour 256 is not a uchar"));
    // colours of another type are not Mesh::colors
    std::ofstream(d / "frgb.ply") << head << "property float blue\nend_header\n0 1 2 0 1 0.5\n3 4 5 7 8 9\n";
    CHECK(read_mesh((d / "frgb.ply").string(), MeshContent::points).colors.empty());
    fs::remove_all(d);
}

TEST_CASE("mesh: fuzzer findings are quick errors (tests/fuzz/regressions/mesh)", "[geometry][mesh]") {
    // Elements without properties announcing 2^31 items each were looped over item by item
    // (2.3 s a line); 2^40 vertices or faces are refused in the header, before allocating.
    const fs::path dir = fs::path(NEMO_TESTS_DIR) / "fuzz/regressions/mesh";
    const std::pair<const char*, const char*> cases[] = {
        {"ply-empty-elements-2e31.ply", "no faces (0 vertices)"},
        {"ply-2e40-vertices.ply", "bad element line 'element vertex 1099511627776'"},
        {"ply-2e40-faces.ply", "bad element line 'element face 1099511627776'"}};
    for (const auto& [name, what] : cases) {
        INFO(name);
        const nemo::Stopwatch w;
        CHECK_THROWS_WITH(read_mesh((dir / name).string()), Catch::Contains(name) && Catch::Contains(what));
        CHECK(w.seconds() < 2.0);  // the old loop: 2.3 s a line in a release build
    }
}

TEST_CASE("mesh: samples lie on the surface and fill it uniformly", "[geometry][mesh]") {
    Mesh m;
    for (const auto& v : kV) m.vertices.push_back({v[0], v[1], v[2]});
    for (const auto& f : kFaces)
        for (size_t j = 2; j < f.size(); ++j) m.triangles.push_back({f[0], f[j - 1], f[j]});
    const int n = 96000;
    const auto pts = sample_surface(m, n, 5);
    REQUIRE(pts.size() == size_t(n));
    // On the surface: on a face (one coordinate at +-1), inside the others' range.
    // Uniform: 6 faces x 4 x 4 cells of equal area get n / 96 each (Pearson chi-square over
    // 95 degrees of freedom: mean 95, sd 13.8; 150 is p < 1e-4). The +z face is made of
    // triangles of different sizes, so this also checks the choice of triangle by area.
    std::vector<int> count(96, 0);
    double worst = 0;
    for (const auto& p : pts) {
        int axis = 0;
        for (int c = 1; c < 3; ++c)
            if (std::abs(p[size_t(c)]) > std::abs(p[size_t(axis)])) axis = c;
        worst = std::max(worst, std::abs(std::abs(p[size_t(axis)]) - 1));
        const int face = axis * 2 + (p[size_t(axis)] > 0);
        const double u = p[size_t((axis + 1) % 3)], v = p[size_t((axis + 2) % 3)];
        REQUIRE(std::abs(u) <= 1 + 1e-12);
        REQUIRE(std::abs(v) <= 1 + 1e-12);
        const int cu = std::min(3, int((u + 1) * 2)), cv = std::min(3, int((v + 1) * 2));
        ++count[size_t(face * 16 + cu * 4 + cv)];
    }
    CHECK(worst < 1e-12);
    double chi2 = 0;
    const double expect = n / 96.0;
    for (int c : count) chi2 += (c - expect) * (c - expect) / expect;
    INFO("chi-square " << chi2);
    CHECK(chi2 < 150);
    CHECK(sample_surface(m, 10, 5) == std::vector<std::array<double, 3>>(pts.begin(), pts.begin() + 10));
    CHECK(sample_surface(m, 10, 6) != sample_surface(m, 10, 5));
}

TEST_CASE("mesh: the anchor's NeMO frame is the training's normalisation", "[geometry][mesh]") {
    Mesh m;
    for (const auto& v : kV) m.vertices.push_back({v[0], v[1], v[2]});
    for (const auto& f : kFaces)
        for (size_t j = 2; j < f.size(); ++j) m.triangles.push_back({f[0], f[j - 1], f[j]});
    // The cube 5 units in front of the camera, axes aligned: only its z = -1 face (camera
    // z = 4) is visible, centred on the axis, reaching 1 in max-norm. So the origin goes to
    // (0, 0, 4) in camera terms, the scale is 1/3, and t = s * (t_anchor - c) = (0, 0, 1/3).
    const MeshToNemo f = anchor_nemo_frame(m, {1, 0, 0, 0, 1, 0, 0, 0, 1}, {0, 0, 5});
    CHECK(f.scale == Approx(1.0 / 3).epsilon(0.01));
    CHECK(f.t[0] == Approx(0).margin(1e-3));
    CHECK(f.t[1] == Approx(0).margin(1e-3));
    CHECK(f.t[2] == Approx(1.0 / 3).epsilon(0.01));
    // Turned 90 degrees about y, the camera sees the cube's x = +1 face only (at camera
    // z = 7): the frame keeps the camera's axes, centred on that face.
    const MeshToNemo g = anchor_nemo_frame(m, {0, 0, 1, 0, 1, 0, -1, 0, 0}, {0, 0, 8});
    CHECK(g.R == std::array<double, 9>{0, 0, 1, 0, 1, 0, -1, 0, 0});
    CHECK(g.scale == Approx(1.0 / 3).epsilon(0.01));
    CHECK(g.t[0] == Approx(0).margin(2e-3));
    CHECK(g.t[2] == Approx(1.0 / 3).epsilon(0.01));
    CHECK_THROWS_WITH(anchor_nemo_frame(m, {1, 0, 0, 0, 1, 0, 0, 0, 1}, {0, 0, 0.5}),
                      Catch::Contains("not in front of the anchor camera"));
}

TEST_CASE("mesh: mesh_pose turns a pose of NeMO points into the mesh's pose", "[geometry][mesh]") {
    // mesh -> NeMO: s = 0.004, R = 90 degrees about z; mesh -> camera: 90 degrees about x.
    MeshToNemo m;
    m.scale = 0.004;
    m.R = {0, -1, 0, 1, 0, 0, 0, 0, 1};
    m.t = {0.1, -0.2, 0.3};
    const std::array<double, 9> Rc{1, 0, 0, 0, 0, -1, 0, 1, 0};
    const std::array<double, 3> tc{20, -10, 600};
    // What PnP finds on NeMO points times 1 / s: p_cam = R q + t for q = (s Rm p + tm) / s,
    // i.e. R = Rc Rm^T and t = tc - R tm / s.
    Pose4 T{};
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j)
            for (int k = 0; k < 3; ++k) T[size_t(i * 4 + j)] += Rc[size_t(i * 3 + k)] * m.R[size_t(j * 3 + k)];
        T[size_t(i * 4 + 3)] = tc[size_t(i)];
        for (int j = 0; j < 3; ++j) T[size_t(i * 4 + 3)] -= T[size_t(i * 4 + j)] * m.t[size_t(j)] / m.scale;
    }
    T[15] = 1;
    const Pose4 P = mesh_pose(T, m);
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) CHECK(P[size_t(i * 4 + j)] == Approx(Rc[size_t(i * 3 + j)]).margin(1e-12));
        CHECK(P[size_t(i * 4 + 3)] == Approx(tc[size_t(i)]).epsilon(1e-12));
    }
    CHECK(P[15] == 1);
}

TEST_CASE("mesh: mesh_to_nemo metadata survives save, load and transform", "[nets][mesh]") {
    const fs::path d = scratch();
    set_num_threads(1);  // a 16-point encode: threads only wait for each other
    const Model model = Model::load(std::string(NEMO_TESTS_DIR) + "/../weights/default/model.safetensors");
    std::vector<Tensor> t = {image_to_tensor(load_image(std::string(NEMO_TESTS_DIR) +
                                                         "/../weights/default/demo/templates/template_0.png"))};
    NemoObject o = model.encode(t, 16, 0);
    Similarity m;
    m.scale = 0.25f;
    m.rotation = {0, -1, 0, 1, 0, 0, 0, 0, 1};
    m.translation = {0.1f, 0.2f, 0.3f};
    o.mesh_to_nemo = m;
    o.save((d / "a.nemo").string());
    const NemoObject back = NemoObject::load((d / "a.nemo").string());
    REQUIRE(back.mesh_to_nemo);
    CHECK(back.mesh_to_nemo->scale == 0.25f);
    CHECK(back.mesh_to_nemo->rotation == m.rotation);
    CHECK(back.mesh_to_nemo->translation == m.translation);
    // Moved by T (scale 2, shift x): p_nemo' = 2 (s R p + t) + (1, 0, 0).
    Similarity T;
    T.scale = 2;
    T.translation = {1, 0, 0};
    const NemoObject moved = model.transform(back, T);
    REQUIRE(moved.mesh_to_nemo);
    CHECK(moved.mesh_to_nemo->scale == 0.5f);
    CHECK(moved.mesh_to_nemo->translation == std::array<float, 3>{1.2f, 0.4f, 0.6f});
    // Two NeMOs of different anchor frames do not concatenate.
    NemoObject other = o;
    other.mesh_to_nemo->scale = 0.5f;
    const std::vector<NemoObject> both = {o, other};
    CHECK_THROWS_WITH(model.concat(both), Catch::Contains("different mesh_to_nemo"));
    fs::remove_all(d);
}

#ifdef NEMO_CLI
TEST_CASE("mesh: nemo encode --mesh --anchor-pose", "[cli][mesh]") {
    const fs::path d = scratch();
    write_ascii_ply(d / "cube.ply");
    const std::string tpl = std::string(NEMO_TESTS_DIR) + "/../weights/default/demo/templates/template_";
    const std::string imgs = tpl + "0.png " + tpl + "1.png";
    const std::string out = (d / "cube.nemo").string();
    const std::string base = "encode --quiet --threads 2 --num-points 300 --out " + out + " ";
    auto r = test_util::run_nemo(base + "--mesh " + (d / "cube.ply").string() +
                                     " --anchor-pose 1,0,0,0,1,0,0,0,1,0,0,5 " + imgs,
                                 d.string());
    INFO(r.err);
    REQUIRE(r.status == 0);
    r = test_util::run_nemo("info " + out + " > " + (d / "info.txt").string(), d.string());
    std::ifstream info(d / "info.txt");
    CHECK_THAT(std::string(std::istreambuf_iterator<char>(info), std::istreambuf_iterator<char>()),
               Catch::Contains("mesh_to_nemo: scale 0.33"));
    const NemoObject o = NemoObject::load(out);
    REQUIRE(o.num_points() == 300);
    REQUIRE(o.mesh_to_nemo);
    const Similarity& m = *o.mesh_to_nemo;
    CHECK(m.scale == Approx(1.0 / 3).epsilon(0.01));
    CHECK(m.translation[2] == Approx(1.0 / 3).epsilon(0.01));
    // Every sample point maps back onto the cube's surface: p_mesh = (p_nemo - t) / s (R = I).
    for (int64_t i = 0; i < o.num_points(); ++i) {
        double mx = 0;
        for (int c = 0; c < 3; ++c)
            mx = std::max(mx, std::abs((double(o.sample_points.data()[3 * i + c]) - m.translation[size_t(c)]) / m.scale));
        REQUIRE(mx == Approx(1).epsilon(1e-5));
    }
    // User errors: one line on stderr, non-zero exit, no NeMO written.
    fs::remove(out);
    const auto fails = [&](const std::string& args, const std::string& what) {
        const auto res = test_util::run_nemo(base + args + " " + imgs, d.string());
        INFO(args << " -> " << res.err);
        CHECK(res.status != 0);
        CHECK(std::count(res.err.begin(), res.err.end(), '\n') == 1);
        CHECK_THAT(res.err, Catch::Contains(what));
        CHECK_FALSE(fs::exists(out));
    };
    fails("--mesh " + (d / "cube.ply").string(), "go together");
    fails("--mesh " + (d / "cube.ply").string() + " --anchor-pose 1,0,0,0,1,0,0,0,2,0,0,5", "not a rotation");
    fails("--mesh " + (d / "cube.ply").string() + " --anchor-pose 1,0,0,0,1,0,0,0,1,0,0", "12 comma-separated");
    fails("--mesh " + (d / "cube.ply").string() + " --anchor-pose 1,0,0,0,1,0,0,0,1,0,0,0.5", "in front");
    fails("--mesh " + (d / "none.ply").string() + " --anchor-pose 1,0,0,0,1,0,0,0,1,0,0,5", "none.ply");
    fs::remove_all(d);
}
#endif
