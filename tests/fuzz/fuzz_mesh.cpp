// libFuzzer target: any bytes read as a mesh (PLY ascii / binary little or big endian when
// they start with "ply", else OBJ) give a mesh whose faces index its vertices, or a
// nemo::Error; a mesh then samples points on its surface, inside its bounding box.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>

#include "core/error.hpp"
#include "geometry/mesh.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    using namespace nemo;
    const std::string bytes(reinterpret_cast<const char*>(data), size);
    try {
        const geometry::Mesh m = geometry::parse_mesh(bytes, bytes.rfind("ply", 0) == 0, "fuzz-input");
        for (const auto& t : m.triangles)
            for (int i : t)
                if (i < 0 || size_t(i) >= m.vertices.size()) __builtin_trap();
        const auto points = geometry::sample_surface(m, 16, 1);
        for (int a = 0; a < 3; ++a) {
            double lo = INFINITY, hi = -INFINITY;
            for (const auto& v : m.vertices) lo = std::min(lo, v[size_t(a)]), hi = std::max(hi, v[size_t(a)]);
            const double slack = 1e-9 * std::max(1.0, std::max(std::fabs(lo), std::fabs(hi)));
            for (const auto& p : points)
                if (!(p[size_t(a)] >= lo - slack && p[size_t(a)] <= hi + slack)) __builtin_trap();
        }
    } catch (const Error&) {
    }
    return 0;
}
