#include "geometry/mesh.hpp"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <random>
#include <sstream>

#include "core/error.hpp"

namespace nemo::geometry {

namespace {

using V3 = std::array<double, 3>;

std::string read_all(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    NEMO_CHECK(in, "mesh ", path, ": cannot open (", std::strerror(errno), ")");
    std::string s((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    NEMO_CHECK(!in.bad(), "mesh ", path, ": read error");
    return s;
}

// ---- PLY ------------------------------------------------------------------------------
enum class Fmt { ascii, le, be };

struct Prop {
    std::string name;
    int type = 0;       // bytes of the scalar (or of the list items)
    bool is_float = false, is_signed = false;
    bool list = false;
    int count_type = 0;  // bytes of the list count
};

struct Element {
    std::string name;
    int64_t count = 0;
    std::vector<Prop> props;
};

// The vertex properties read as Mesh::colors (uchar only).
const char* const kColours[3] = {"red", "green", "blue"};

// PLY scalar type name -> (bytes, float, signed); 0 bytes for an unknown name.
std::array<int, 3> ply_type(const std::string& t) {
    if (t == "char" || t == "int8") return {1, 0, 1};
    if (t == "uchar" || t == "uint8") return {1, 0, 0};
    if (t == "short" || t == "int16") return {2, 0, 1};
    if (t == "ushort" || t == "uint16") return {2, 0, 0};
    if (t == "int" || t == "int32") return {4, 0, 1};
    if (t == "uint" || t == "uint32") return {4, 0, 0};
    if (t == "float" || t == "float32") return {4, 1, 1};
    if (t == "double" || t == "float64") return {8, 1, 1};
    return {0, 0, 0};
}

class PlyBody {
public:
    PlyBody(const std::string& path, const std::string& data, size_t pos, Fmt fmt)
        : path_(path), d_(data), p_(pos), fmt_(fmt) {}

    double next(int bytes, bool is_float, bool is_signed) {
        if (fmt_ == Fmt::ascii) return next_ascii();
        NEMO_CHECK(p_ + size_t(bytes) <= d_.size(), "mesh ", path_, ": file ends inside the data");
        unsigned char b[8];
        std::memcpy(b, d_.data() + p_, size_t(bytes));
        p_ += size_t(bytes);
        if (fmt_ == Fmt::be) std::reverse(b, b + bytes);  // data little-endian from here on
        uint64_t u = 0;
        for (int i = bytes - 1; i >= 0; --i) u = u << 8 | b[i];
        if (is_float) {
            if (bytes == 4) {
                float f;
                const uint32_t u32 = uint32_t(u);
                std::memcpy(&f, &u32, 4);
                return f;
            }
            double x;
            std::memcpy(&x, &u, 8);
            return x;
        }
        if (is_signed && bytes < 8 && (u >> (8 * bytes - 1)) & 1) return double(int64_t(u) - (int64_t(1) << (8 * bytes)));
        return double(u);
    }
    bool at_end_ascii() {
        while (p_ < d_.size() && std::isspace(static_cast<unsigned char>(d_[p_]))) ++p_;
        return p_ >= d_.size();
    }
    size_t remaining() const { return d_.size() - p_; }

private:
    double next_ascii() {
        NEMO_CHECK(!at_end_ascii(), "mesh ", path_, ": file ends inside the data");
        const char* start = d_.c_str() + p_;
        char* end = nullptr;
        const double v = std::strtod(start, &end);
        NEMO_CHECK(end != start, "mesh ", path_, ": '", std::string(start, std::min<size_t>(12, remaining())),
                   "' is not a number");
        p_ += size_t(end - start);
        return v;
    }
    const std::string& path_;
    const std::string& d_;
    size_t p_;
    Fmt fmt_;
};

Mesh read_ply(const std::string& path, const std::string& data) {
    const size_t end = data.find("end_header");
    NEMO_CHECK(data.rfind("ply", 0) == 0 && end != std::string::npos, "mesh ", path,
               ": not a PLY file (no 'ply' ... 'end_header' header)");
    size_t body = data.find('\n', end);
    NEMO_CHECK(body != std::string::npos, "mesh ", path, ": header does not end with a newline");
    ++body;
    std::istringstream header(data.substr(0, end));
    std::string line;
    Fmt fmt = Fmt::ascii;
    bool have_format = false;
    std::vector<Element> elements;
    while (std::getline(header, line)) {
        std::istringstream ls(line);
        std::string word;
        ls >> word;
        if (word == "format") {
            std::string f;
            ls >> f;
            NEMO_CHECK(f == "ascii" || f == "binary_little_endian" || f == "binary_big_endian",
                       "mesh ", path, ": unknown PLY format '", f, "'");
            fmt = f == "ascii" ? Fmt::ascii : f == "binary_little_endian" ? Fmt::le : Fmt::be;
            have_format = true;
        } else if (word == "element") {
            Element e;
            ls >> e.name >> e.count;
            NEMO_CHECK(ls && e.count >= 0 && e.count <= (int64_t(1) << 31), "mesh ", path,
                       ": bad element line '", line, "'");
            elements.push_back(e);
        } else if (word == "property") {
            NEMO_CHECK(!elements.empty(), "mesh ", path, ": property before any element");
            Prop p;
            std::string t;
            ls >> t;
            if (t == "list") {
                std::string ct, it;
                ls >> ct >> it >> p.name;
                const auto c = ply_type(ct), i = ply_type(it);
                NEMO_CHECK(c[0] && !c[1] && i[0], "mesh ", path, ": bad list property '", line, "'");
                p.list = true;
                p.count_type = c[0];
                p.type = i[0], p.is_float = i[1], p.is_signed = i[2];
            } else {
                const auto k = ply_type(t);
                ls >> p.name;
                NEMO_CHECK(k[0], "mesh ", path, ": unknown property type in '", line, "'");
                p.type = k[0], p.is_float = k[1], p.is_signed = k[2];
            }
            elements.back().props.push_back(p);
        }
    }
    NEMO_CHECK(have_format, "mesh ", path, ": PLY header has no format line");
    PlyBody in(path, data, body, fmt);
    Mesh m;
    for (const Element& e : elements) {
        // Every item takes at least one byte (binary) or character (ASCII): refuse counts the
        // file cannot hold before reserving memory for them.
        NEMO_CHECK(e.props.empty() || e.count <= int64_t(in.remaining()), "mesh ", path,
                   ": element ", e.name, " declares ", e.count, " items, more than the file holds");
        int ix = -1, iy = -1, iz = -1, iface = -1;
        int irgb[3] = {-1, -1, -1};
        for (size_t k = 0; k < e.props.size(); ++k) {
            const Prop& p = e.props[k];
            const std::string& n = p.name;
            if (n == "x") ix = int(k);
            if (n == "y") iy = int(k);
            if (n == "z") iz = int(k);
            if (n == "vertex_indices" || n == "vertex_index") iface = int(k);
            const bool uchar = !p.list && p.type == 1 && !p.is_float && !p.is_signed;
            for (int c = 0; c < 3; ++c)
                if (uchar && n == kColours[c]) irgb[c] = int(k);
        }
        const bool is_vertex = e.name == "vertex", is_face = e.name == "face";
        const bool coloured = is_vertex && irgb[0] >= 0 && irgb[1] >= 0 && irgb[2] >= 0;
        NEMO_CHECK(!is_vertex || (ix >= 0 && iy >= 0 && iz >= 0), "mesh ", path,
                   ": vertex element lacks x, y or z");
        NEMO_CHECK(!is_face || (iface >= 0 && e.props[size_t(iface)].list), "mesh ", path,
                   ": face element lacks a vertex_indices list");
        if (e.props.empty()) continue;  // items of no properties take no bytes: nothing to read
        if (is_vertex) m.vertices.reserve(size_t(e.count));
        if (coloured) m.colors.reserve(size_t(e.count));
        std::vector<int> poly;
        for (int64_t i = 0; i < e.count; ++i) {
            V3 v{};
            std::array<uint8_t, 3> rgb{};
            for (size_t k = 0; k < e.props.size(); ++k) {
                const Prop& p = e.props[k];
                if (!p.list) {
                    const double x = in.next(p.type, p.is_float, p.is_signed);
                    if (is_vertex && int(k) == ix) v[0] = x;
                    if (is_vertex && int(k) == iy) v[1] = x;
                    if (is_vertex && int(k) == iz) v[2] = x;
                    for (int c = 0; coloured && c < 3; ++c)
                        if (int(k) == irgb[c]) {
                            // ASCII holds any number where the header says uchar
                            NEMO_CHECK(x >= 0 && x <= 255 && x == std::floor(x), "mesh ", path,
                                       ": vertex ", i, ": colour ", x, " is not a uchar");
                            rgb[size_t(c)] = uint8_t(x);
                        }
                    continue;
                }
                const double cnt = in.next(p.count_type, false, false);
                NEMO_CHECK(cnt >= 0 && cnt <= 1e6 && cnt == std::floor(cnt), "mesh ", path,
                           ": bad list length ", cnt, " in element ", e.name);
                poly.clear();
                for (int j = 0; j < int(cnt); ++j) {
                    const double x = in.next(p.type, p.is_float, p.is_signed);
                    if (is_face && int(k) == iface) {
                        NEMO_CHECK(x >= 0 && x < double(m.vertices.size()) && x == std::floor(x), "mesh ",
                                   path, ": face ", i, " uses vertex ", x, " of ", m.vertices.size());
                        poly.push_back(int(x));
                    }
                }
                for (size_t j = 2; j < poly.size(); ++j) m.triangles.push_back({poly[0], poly[j - 1], poly[j]});
            }
            if (is_vertex) m.vertices.push_back(v);
            if (coloured) m.colors.push_back(rgb);
        }
    }
    return m;
}

// ---- OBJ ------------------------------------------------------------------------------
Mesh read_obj(const std::string& path, const std::string& data) {
    Mesh m;
    std::istringstream in(data);
    std::string line;
    int line_no = 0;
    while (std::getline(in, line)) {
        ++line_no;
        std::istringstream ls(line);
        std::string tag;
        ls >> tag;
        if (tag == "v") {
            V3 v{};
            ls >> v[0] >> v[1] >> v[2];
            NEMO_CHECK(ls, "mesh ", path, ": line ", line_no, ": bad vertex '", line, "'");
            m.vertices.push_back(v);
        } else if (tag == "f") {
            std::vector<int> poly;
            std::string ref;
            while (ls >> ref) {  // "i", "i/t", "i//n", "i/t/n"; negative = from the end
                const long k = std::strtol(ref.c_str(), nullptr, 10);
                const long idx = k < 0 ? long(m.vertices.size()) + k : k - 1;
                NEMO_CHECK(k != 0 && idx >= 0 && idx < long(m.vertices.size()), "mesh ", path, ": line ",
                           line_no, ": face uses vertex '", ref, "' of ", m.vertices.size());
                poly.push_back(int(idx));
            }
            for (size_t j = 2; j < poly.size(); ++j) m.triangles.push_back({poly[0], poly[j - 1], poly[j]});
        }
    }
    return m;
}

V3 sub(const V3& a, const V3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
V3 cross(const V3& a, const V3& b) {
    return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double norm(const V3& a) { return std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]); }

}  // namespace

Mesh read_mesh(const std::string& path, MeshContent need) {
    const auto dot = path.rfind('.');
    std::string ext = dot == std::string::npos ? "" : path.substr(dot + 1);
    for (char& c : ext) c = char(std::tolower(static_cast<unsigned char>(c)));
    NEMO_CHECK(ext == "ply" || ext == "obj", "mesh ", path, ": unknown mesh format (.ply or .obj)");
    return parse_mesh(read_all(path), ext == "ply", path, need);
}

Mesh parse_mesh(const std::string& data, bool ply, const std::string& path, MeshContent need) {
    Mesh m = ply ? read_ply(path, data) : read_obj(path, data);
    for (const V3& v : m.vertices)
        NEMO_CHECK(std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]), "mesh ", path,
                   ": a vertex is not finite");
    NEMO_CHECK(need == MeshContent::points || !m.triangles.empty(), "mesh ", path, ": has no faces (", m.vertices.size(),
               " vertices): a point cloud is no surface to sample");
    return m;
}

std::vector<V3> sample_surface(const Mesh& mesh, int n, uint64_t seed) {
    NEMO_CHECK(n >= 1, "sample_surface: n = ", n, " must be >= 1");
    std::vector<double> cum;
    double total = 0;
    for (const auto& tr : mesh.triangles) {
        const V3 &a = mesh.vertices[size_t(tr[0])], &b = mesh.vertices[size_t(tr[1])],
                 &c = mesh.vertices[size_t(tr[2])];
        total += 0.5 * norm(cross(sub(b, a), sub(c, a)));
        cum.push_back(total);
    }
    NEMO_CHECK(total > 0 && std::isfinite(total), "sample_surface: the mesh has no surface area");
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> U(0.0, 1.0);
    std::vector<V3> out(static_cast<size_t>(n));
    for (V3& p : out) {
        const size_t k = size_t(std::upper_bound(cum.begin(), cum.end(), U(rng) * total) - cum.begin());
        const auto& tr = mesh.triangles[std::min(k, cum.size() - 1)];
        const V3 &a = mesh.vertices[size_t(tr[0])], &b = mesh.vertices[size_t(tr[1])],
                 &c = mesh.vertices[size_t(tr[2])];
        // sqrt makes the barycentric coordinates uniform over the triangle's area
        const double r1 = std::sqrt(U(rng)), r2 = U(rng);
        const double wa = 1 - r1, wb = r1 * (1 - r2), wc = r1 * r2;
        for (int i = 0; i < 3; ++i) p[size_t(i)] = wa * a[size_t(i)] + wb * b[size_t(i)] + wc * c[size_t(i)];
    }
    return out;
}

MeshToNemo anchor_nemo_frame(const Mesh& mesh, const std::array<double, 9>& R,
                             const std::array<double, 3>& t, int resolution) {
    NEMO_CHECK(resolution >= 8, "anchor_nemo_frame: resolution ", resolution, " must be >= 8");
    std::vector<V3> cam(mesh.vertices.size());
    double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
    for (size_t i = 0; i < cam.size(); ++i) {
        const V3& v = mesh.vertices[i];
        for (int r = 0; r < 3; ++r)
            cam[i][size_t(r)] = R[size_t(r * 3)] * v[0] + R[size_t(r * 3 + 1)] * v[1] + R[size_t(r * 3 + 2)] * v[2] + t[size_t(r)];
        NEMO_CHECK(cam[i][2] > 0, "the mesh is not in front of the anchor camera (a vertex has z = ", cam[i][2],
                   " after the anchor pose): check --anchor-pose (R row-major, t in mesh units)");
        const double u = cam[i][0] / cam[i][2], w = cam[i][1] / cam[i][2];
        x0 = std::min(x0, u), x1 = std::max(x1, u), y0 = std::min(y0, w), y1 = std::max(y1, w);
    }
    // A square grid of rays through the normalised image plane (x/z, y/z) over the projection.
    const double step = std::max(x1 - x0, y1 - y0) / resolution;
    NEMO_CHECK(step > 0, "anchor_nemo_frame: the mesh projects to a single point");
    const int gw = int((x1 - x0) / step) + 1, gh = int((y1 - y0) / step) + 1;
    std::vector<double> zbuf(size_t(gw) * gh, std::numeric_limits<double>::infinity());
    for (const auto& tr : mesh.triangles) {
        const V3 &a = cam[size_t(tr[0])], &b = cam[size_t(tr[1])], &c = cam[size_t(tr[2])];
        const double ax = a[0] / a[2], ay = a[1] / a[2], bx = b[0] / b[2], by = b[1] / b[2],
                     cx = c[0] / c[2], cy = c[1] / c[2];
        const double area = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay);
        if (std::abs(area) < 1e-300) continue;  // seen edge-on: covers no ray
        const int i0 = std::max(0, int(std::ceil((std::min({ax, bx, cx}) - x0) / step - 0.5)));
        const int i1 = std::min(gw - 1, int(std::floor((std::max({ax, bx, cx}) - x0) / step - 0.5)));
        const int j0 = std::max(0, int(std::ceil((std::min({ay, by, cy}) - y0) / step - 0.5)));
        const int j1 = std::min(gh - 1, int(std::floor((std::max({ay, by, cy}) - y0) / step - 0.5)));
        for (int j = j0; j <= j1; ++j)
            for (int i = i0; i <= i1; ++i) {
                const double px = x0 + (i + 0.5) * step, py = y0 + (j + 0.5) * step;
                const double l1 = ((px - ax) * (cy - ay) - (cx - ax) * (py - ay)) / area;
                const double l2 = ((bx - ax) * (py - ay) - (px - ax) * (by - ay)) / area;
                const double l0 = 1 - l1 - l2;
                if (l0 < 0 || l1 < 0 || l2 < 0) continue;
                // 1/z is affine in the image plane (perspective-correct depth)
                const double z = 1 / (l0 / a[2] + l1 / b[2] + l2 / c[2]);
                double& slot = zbuf[size_t(j) * gw + i];
                slot = std::min(slot, z);
            }
    }
    std::vector<V3> vis;
    for (int j = 0; j < gh; ++j)
        for (int i = 0; i < gw; ++i) {
            const double z = zbuf[size_t(j) * gw + i];
            if (std::isfinite(z)) vis.push_back({(x0 + (i + 0.5) * step) * z, (y0 + (j + 0.5) * step) * z, z});
        }
    NEMO_CHECK(!vis.empty(), "anchor_nemo_frame: no surface is visible from the anchor camera");
    V3 c{0, 0, 0};
    for (const V3& p : vis)
        for (int k = 0; k < 3; ++k) c[size_t(k)] += p[size_t(k)] / double(vis.size());
    double ext = 0;
    for (const V3& p : vis)
        for (int k = 0; k < 3; ++k) ext = std::max(ext, std::abs(p[size_t(k)] - c[size_t(k)]));
    NEMO_CHECK(ext > 0, "anchor_nemo_frame: the visible surface is a single point");
    MeshToNemo f;
    f.scale = (1.0 / 3.0) / ext;  // training's NEMO_EXTENT
    f.R = R;
    for (int k = 0; k < 3; ++k) f.t[size_t(k)] = f.scale * (t[size_t(k)] - c[size_t(k)]);
    return f;
}

Pose4 mesh_pose(const Pose4& T, const MeshToNemo& m) {
    Pose4 out{};
    for (int i = 0; i < 3; ++i) {
        double t = T[size_t(i * 4 + 3)];
        for (int j = 0; j < 3; ++j) {
            double r = 0;
            for (int k = 0; k < 3; ++k) r += T[size_t(i * 4 + k)] * m.R[size_t(k * 3 + j)];
            out[size_t(i * 4 + j)] = r;
            t += T[size_t(i * 4 + j)] * m.t[size_t(j)] / m.scale;
        }
        out[size_t(i * 4 + 3)] = t;
    }
    out[15] = 1;
    return out;
}

}  // namespace nemo::geometry
