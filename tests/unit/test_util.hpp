#pragma once
// Small helpers shared by the unit tests.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "kernels/types.hpp"

namespace test_util {

// The epilogues of kernels/types.hpp in double, GELU with the exact erf.
inline double act_ref(nemo::kernels::Epilogue ep, double x) {
    using nemo::kernels::Epilogue;
    switch (ep) {
        case Epilogue::none: return x;
        case Epilogue::relu: return x > 0 ? x : 0;
        case Epilogue::gelu: return 0.5 * x * (1.0 + std::erf(x / std::sqrt(2.0)));
        case Epilogue::leaky_relu: return x > 0 ? x : 0.01 * x;
    }
    return x;
}

// n normal floats from a seeded mt19937.
inline std::vector<float> randn(size_t n, uint32_t seed, float mean = 0.0f, float sd = 1.0f) {
    std::mt19937 rng(seed);
    std::normal_distribution<float> d(mean, sd);
    std::vector<float> v(n);
    for (auto& x : v) x = d(rng);
    return v;
}

// The message of the nemo::Error that fn throws, or "" if it throws none.
inline std::string error_of(const std::function<void()>& fn) {
    try {
        fn();
    } catch (const nemo::Error& e) {
        return e.what();
    }
    return "";
}

// A 16-bit greyscale PNG (as depth cameras write them; stb_image_write has no 16-bit
// output), zlib "stored" blocks: valid, uncompressed, small enough for test images.
inline void write_png16(const std::string& path, int w, int h, const std::vector<uint16_t>& v) {
    const auto crc = [](const std::string& s) {
        uint32_t c = 0xFFFFFFFFu;
        for (unsigned char b : s) {
            c ^= b;
            for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
        }
        return c ^ 0xFFFFFFFFu;
    };
    const auto be32 = [](uint32_t x) {
        return std::string{char(x >> 24), char(x >> 16), char(x >> 8), char(x)};
    };
    std::string raw;  // filter byte 0 per row, big-endian samples
    for (int y = 0; y < h; ++y) {
        raw.push_back(0);
        for (int x = 0; x < w; ++x) {
            raw.push_back(char(v[size_t(y) * w + x] >> 8));
            raw.push_back(char(v[size_t(y) * w + x] & 0xFF));
        }
    }
    std::string z = "\x78\x01";
    uint32_t a = 1, b = 0;
    for (unsigned char c : raw) a = (a + c) % 65521, b = (b + a) % 65521;
    for (size_t p = 0; p < raw.size() || p == 0; p += 65535) {
        const size_t n = std::min<size_t>(65535, raw.size() - p);
        z.push_back(p + n >= raw.size() ? 1 : 0);
        z += std::string{char(n & 0xFF), char(n >> 8), char(~n & 0xFF), char((~n >> 8) & 0xFF)};
        z += raw.substr(p, n);
    }
    z += be32(b << 16 | a);
    const auto chunk = [&](const std::string& type, const std::string& data) {
        return be32(uint32_t(data.size())) + type + data + be32(crc(type + data));
    };
    const std::string ihdr = be32(uint32_t(w)) + be32(uint32_t(h)) + std::string{16, 0, 0, 0, 0};
    std::ofstream f(path, std::ios::binary);
    f << "\x89PNG\r\n\x1a\n" << chunk("IHDR", ihdr) << chunk("IDAT", z) << chunk("IEND", "");
}

#ifdef NEMO_CLI
struct CliResult {
    int status = 0;
    std::string err;  // stderr
};
// Runs the built nemo binary with `args` (shell words), capturing stderr.
inline CliResult run_nemo(const std::string& args, const std::string& scratch) {
    const std::string err = scratch + "/stderr.txt";
    const int rc = std::system((std::string(NEMO_CLI) + " " + args + " 2>" + err).c_str());
    std::ifstream in(err);
    CliResult r;
    r.err.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
    r.status = rc;
    return r;
}
#endif

}  // namespace test_util
