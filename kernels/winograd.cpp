// Winograd F(m x m, 3x3); see winograd.hpp.
#include "kernels/winograd.hpp"

#include <algorithm>
#include <cstring>
#include <vector>

#include "core/error.hpp"
#include "kernels/microkernels.hpp"
#include "kernels/packed_io.hpp"
#include "kernels/scratch.hpp"

namespace nemo::kernels {

namespace {

// Winograd F(m, 3)'s G [a x 3] (Lavin & Gray), a = m + 2, applied to the weights at pack
// time in double; B^T and A^T, which the transforms apply, are in microkernels.hpp.
constexpr double kG2[12] = {1, 0, 0, 0.5, 0.5, 0.5, 0.5, -0.5, 0.5, 0, 0, 1};
constexpr double kG4[18] = {1.0 / 4,  0,         0,          -1.0 / 6, -1.0 / 6, -1.0 / 6,
                            -1.0 / 6, 1.0 / 6,   -1.0 / 6,   1.0 / 24, 1.0 / 12, 1.0 / 6,
                            1.0 / 24, -1.0 / 12, 1.0 / 6,    0,        0,        1};

void check_tile(int m) { NEMO_CHECK(m == 2 || m == 4, "Winograd3x3: tile ", m, " (supported: 2, 4)"); }

}  // namespace

Winograd3x3 Winograd3x3::pack(const float* w_oihw, const float* bias, int64_t cout,
                              int64_t cin, int tile, Precision precision) {
    NEMO_CHECK(cout > 0 && cin > 0, "Winograd3x3::pack: bad shape [", cout, ", ", cin,
               ", 3, 3]");
    check_tile(tile);
    const int a = tile + 2;
    const double* g_mat = tile == 2 ? kG2 : kG4;
    Winograd3x3 wg;
    wg.cin_ = cin;
    wg.cout_ = cout;
    wg.m_ = tile;
    // U = G g G^T, in double.
    std::vector<std::vector<float>> u(size_t(a * a), std::vector<float>(size_t(cout * cin)));
    for (int64_t o = 0; o < cout; ++o)
        for (int64_t i = 0; i < cin; ++i) {
            const float* g = w_oihw + (o * cin + i) * 9;
            double gg[6][3];  // G g
            for (int r = 0; r < a; ++r)
                for (int c = 0; c < 3; ++c)
                    gg[r][c] = g_mat[r * 3] * g[c] + g_mat[r * 3 + 1] * g[3 + c] +
                               g_mat[r * 3 + 2] * g[6 + c];
            for (int r = 0; r < a; ++r)
                for (int c = 0; c < a; ++c)
                    u[size_t(r * a + c)][size_t(o * cin + i)] =
                        float(gg[r][0] * g_mat[c * 3] + gg[r][1] * g_mat[c * 3 + 1] +
                              gg[r][2] * g_mat[c * 3 + 2]);
        }
    for (int k = 0; k < a * a; ++k)
        wg.weights_.push_back(PackedWeights::pack(u[size_t(k)].data(), cout, cin, precision));
    wg.bias_.assign(size_t(cout), 0.0f);
    if (bias) std::copy(bias, bias + cout, wg.bias_.begin());
    return wg;
}

void Winograd3x3::forward(const float* x, int64_t n, int64_t h, int64_t w, float* y,
                          Epilogue ep, bool relu_input, const float* residual) const {
    NEMO_CHECK(cout_ > 0, "Winograd3x3: weights not packed");
    NEMO_CHECK(n > 0 && h > 0 && w > 0, "Winograd3x3: empty input [", n, ", ", h, ", ", w, ", ",
               cin_, "]");
    NEMO_CHECK(ep == Epilogue::none || ep == Epilogue::relu,
               "Winograd3x3: only none or relu epilogues");
    const int m = m_, a = m + 2, aa = a * a;
    const int64_t cin = cin_, cout = cout_;
    const int64_t th = (h + m - 1) / m, tw = (w + m - 1) / m, tiles = n * th * tw;
    constexpr int64_t kScratchFloats = int64_t(1) << 22;
    // Tiles per pass so the transformed tiles fit a bounded scratch, in equal passes.
    const int64_t most = std::clamp<int64_t>(kScratchFloats / (aa * (cin + cout)), 1, tiles);
    const int64_t passes = (tiles + most - 1) / most, chunk = (tiles + passes - 1) / passes;
    const detail::IsaKernels& K = detail::active_kernels();
    // With bf16 products, V is kept as the bf16 rows linear_bf16 reads (kp values, the
    // last a zero when cin is odd): each tile is transformed into a buffer of the thread's
    // and rounded there, not in a pass of its own over V (what linear() would do).
    const bool v16 = bf16_dot_available() && weights_[0].precision() == Precision::bf16 &&
                     weights_[0].bf16_storage();
    const int64_t kp = detail::bf16_panel_k(cin), ldv = v16 ? kp / 2 : cin;  // V row, floats
    float* v = scratch(Scratch::winograd, size_t(aa * chunk * (ldv + cout)));
    float* mo = v + aa * chunk * ldv;
    for (int64_t t0 = 0; t0 < tiles; t0 += chunk) {
        const int64_t nt = std::min(chunk, tiles - t0);
        // V = B^T d B per tile and channel; v[k, tile, ci] with k = row * a + col.
#pragma omp parallel
        {
        std::vector<float> tile_v(v16 ? size_t(aa * cin) : 0);
#pragma omp for schedule(static)
        for (int64_t q = 0; q < nt; ++q) {
            const int64_t tile = t0 + q, b = tile / (th * tw), r = tile % (th * tw);
            const int64_t y0 = m * (r / tw) - 1, x0 = m * (r % tw) - 1;
            const float* d[36];  // the tile's pixels, null in the zero padding
            for (int i = 0; i < a; ++i)
                for (int j = 0; j < a; ++j) {
                    const int64_t iy = y0 + i, ix = x0 + j;
                    d[i * a + j] = iy < 0 || iy >= h || ix < 0 || ix >= w
                                       ? nullptr
                                       : x + ((b * h + iy) * w + ix) * cin;
                }
            if (!v16) {
                K.winograd_in(m, d, relu_input, cin, v + q * cin, chunk * cin);
                continue;
            }
            K.winograd_in(m, d, relu_input, cin, tile_v.data(), cin);
            for (int k = 0; k < aa; ++k) {
                auto* row = reinterpret_cast<uint16_t*>(v + (k * chunk + q) * ldv);
                K.round_bf16(tile_v.data() + k * cin, row, cin);
                if (kp > cin) row[cin] = 0;
            }
        }
        }
        // The a^2 GEMMs split across the threads, one at a time each (linear() inside an
        // active parallel region runs on its calling thread): one fork instead of a^2.
#pragma omp parallel for schedule(dynamic, 1)
        for (int k = 0; k < aa; ++k) {
            const float* vk = v + k * chunk * ldv;
            float* mk = mo + k * chunk * cout;
            if (v16)
                linear_bf16(reinterpret_cast<const uint16_t*>(vk), nt, kp, weights_[size_t(k)],
                            nullptr, mk, cout);
            else
                linear(vk, nt, cin, weights_[size_t(k)], nullptr, mk, cout);
        }
        // Y = A^T M A, then bias, epilogue, residual.
#pragma omp parallel for schedule(static)
        for (int64_t q = 0; q < nt; ++q) {
            const int64_t tile = t0 + q, b = tile / (th * tw), r = tile % (th * tw);
            const int64_t oy = m * (r / tw), ox = m * (r % tw);
            float* out[16];  // the tile's output pixels, null outside the image
            const float* res[16];
            for (int i = 0; i < m; ++i)
                for (int j = 0; j < m; ++j) {
                    const int64_t pix = (b * h + oy + i) * w + ox + j;
                    const bool inside = oy + i < h && ox + j < w;
                    out[i * m + j] = inside ? y + pix * cout : nullptr;
                    res[i * m + j] = inside && residual ? residual + pix * cout : nullptr;
                }
            K.winograd_out(m, mo + q * cout, chunk * cout, cout, bias_.data(), ep, out,
                           residual ? res : nullptr);
        }
    }
}

double Winograd3x3::flops(int64_t n, int64_t h, int64_t w) const {
    const int64_t m = m_, a = m + 2;
    const double tiles = double(n * ((h + m - 1) / m) * ((w + m - 1) / m));
    // a^2 GEMMs, plus the transforms (about 2 a^2 (a-1) flops per tile and input channel,
    // 2 m a (a-1) + ... per output channel, counted as 4 a^3) and bias / residual.
    return tiles * (2.0 * double(a * a) * double(cout_ * cin_) +
                    4.0 * double(a * a * a) * double(cin_ + cout_)) +
           2.0 * double(n * h * w * cout_);
}


void Winograd3x3::store(PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {cin_, cout_, m_});
    for (size_t k = 0; k < weights_.size(); ++k)
        sink.weights(key + "@w" + std::to_string(k), weights_[k]);
    sink.floats(key + "@bias", bias_);
}

Winograd3x3 Winograd3x3::restore(const PackSource& source, const std::string& key) {
    const auto d = source.ints(key + "@dims", 3);
    expect_dims(d[0] > 0 && d[1] > 0 && (d[2] == 2 || d[2] == 4), key, d);
    Winograd3x3 wg;
    wg.cin_ = d[0];
    wg.cout_ = d[1];
    wg.m_ = int(d[2]);
    const int64_t a = wg.m_ + 2;
    for (int64_t k = 0; k < a * a; ++k) {
        const std::string name = key + "@w" + std::to_string(k);
        wg.weights_.push_back(source.weights(name));
        expect_shape(wg.weights_.back(), wg.cout_, wg.cin_, name);
    }
    wg.bias_ = source.floats(key + "@bias", wg.cout_);
    return wg;
}

}  // namespace nemo::kernels
