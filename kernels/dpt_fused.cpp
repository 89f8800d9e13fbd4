// Exact fused DPT operators; see dpt_fused.hpp for the algebra.
#include "kernels/dpt_fused.hpp"

#include <algorithm>
#include <cstring>
#include <map>
#include <tuple>

#include "core/error.hpp"
#include "kernels/packed_io.hpp"
#include "kernels/resample.hpp"

namespace nemo::kernels {

namespace {

// Tap k (0..2) of the 3x3 conv at output phase p reads transposed-conv output
// s*i + p + k - 1, i.e. input pixel i + off at source phase sp.
struct TapSource {
    int off, sp;
};
TapSource tap_source(int p, int k, int s) {
    const int src = p + k - 1;  // in [-1, s]
    const int off = src < 0 ? -1 : (src >= s ? 1 : 0);
    return {off, src - off * s};
}

float* scratch(int64_t floats) {
    thread_local std::vector<float> buf;
    if (int64_t(buf.size()) < floats) buf.resize(size_t(floats));
    return buf.data();
}

}  // namespace

FusedUpConv3x3 FusedUpConv3x3::pack(const float* wt_iohw, const float* bt, int64_t cin,
                                    int64_t cmid, int s, const float* w3_oihw, const float* b3,
                                    int64_t cout, Precision precision) {
    NEMO_CHECK(cin > 0 && cmid > 0 && cout > 0 && s > 0, "FusedUpConv3x3::pack: bad shape cin ",
               cin, ", cmid ", cmid, ", cout ", cout, ", stride ", s);
    FusedUpConv3x3 f;
    f.cin_ = cin;
    f.cout_ = cout;
    f.s_ = s;

    // Enumerate the blocks: every (output phase, neighbour offset) that some tap reaches.
    std::map<std::tuple<int, int, int, int>, int> index;  // (py, px, di, dj) -> block
    for (int py = 0; py < s; ++py)
        for (int px = 0; px < s; ++px)
            for (int ky = 0; ky < 3; ++ky)
                for (int kx = 0; kx < 3; ++kx) {
                    const TapSource r = tap_source(py, ky, s), c = tap_source(px, kx, s);
                    const auto key = std::make_tuple(py, px, r.off, c.off);
                    if (index.emplace(key, int(f.blocks_.size())).second)
                        f.blocks_.push_back({r.off, c.off, py, px});
                }
    const int64_t nb = int64_t(f.blocks_.size());

    // Transposed-conv weights as [cmid, (sp, ci)] so one GEMM per tap covers all phases.
    const int64_t ss = int64_t(s) * s;
    std::vector<float> wt(size_t(cmid * ss * cin));
    for (int64_t ci = 0; ci < cin; ++ci)
        for (int64_t co = 0; co < cmid; ++co)
            for (int64_t sp = 0; sp < ss; ++sp)
                wt[size_t((co * ss + sp) * cin + ci)] = wt_iohw[(ci * cmid + co) * ss + sp];

    std::vector<float> w(size_t(nb * cout * cin), 0.0f);
    f.bias_.assign(size_t(nb * cout), 0.0f);
    std::vector<float> kt(size_t(cout * cmid));       // 3x3 tap weights [cout, cmid]
    std::vector<float> prod(size_t(cout * ss * cin));  // kt * wt: [cout, (sp, ci)]
    for (int ky = 0; ky < 3; ++ky)
        for (int kx = 0; kx < 3; ++kx) {
            for (int64_t o = 0; o < cout; ++o)
                for (int64_t co = 0; co < cmid; ++co)
                    kt[size_t(o * cmid + co)] = w3_oihw[((o * cmid + co) * 3 + ky) * 3 + kx];
            gemm(false, false, cout, ss * cin, cmid, 1.0f, kt.data(), cmid, wt.data(), ss * cin,
                 0.0f, prod.data(), ss * cin);
            // The tap's share of the transposed-conv bias: kt * bt.
            std::vector<double> kb(size_t(cout), 0.0);
            if (bt)
                for (int64_t o = 0; o < cout; ++o)
                    for (int64_t co = 0; co < cmid; ++co)
                        kb[size_t(o)] += double(kt[size_t(o * cmid + co)]) * bt[co];
            // Each (tap, source phase) belongs to exactly one (output phase, offset).
            for (int py = 0; py < s; ++py)
                for (int px = 0; px < s; ++px) {
                    const TapSource r = tap_source(py, ky, s), c = tap_source(px, kx, s);
                    const int64_t b = index.at(std::make_tuple(py, px, r.off, c.off));
                    const int64_t sp = int64_t(r.sp) * s + c.sp;
                    for (int64_t o = 0; o < cout; ++o) {
                        float* dst = w.data() + (b * cout + o) * cin;
                        const float* src = prod.data() + (o * ss + sp) * cin;
                        for (int64_t ci = 0; ci < cin; ++ci) dst[ci] += src[ci];
                        f.bias_[size_t(b * cout + o)] += float(kb[size_t(o)]);
                    }
                }
        }
    f.weights_ = PackedWeights::pack(w.data(), nb * cout, cin, precision);
    f.out_bias_.assign(size_t(cout), 0.0f);
    if (b3) std::copy(b3, b3 + cout, f.out_bias_.begin());
    return f;
}

void FusedUpConv3x3::forward(const float* x, int64_t n, int64_t h, int64_t w, float* y) const {
    NEMO_CHECK(cout_ > 0, "FusedUpConv3x3: weights not packed");
    NEMO_CHECK(n > 0 && h > 0 && w > 0, "FusedUpConv3x3: empty input [", n, ", ", h, ", ", w,
               ", ", cin_, "]");
    const int64_t s = s_, nb = int64_t(blocks_.size()), cout = cout_;
    const int64_t ho = h * s, wo = w * s, row = nb * cout;
    float* t = scratch(h * w * row);
    for (int64_t b = 0; b < n; ++b) {
        const float* xb = x + b * h * w * cin_;
        float* yb = y + b * ho * wo * cout;
        // t[pixel, block, :] = x[pixel] * M_block^T + bias_block, for every input pixel.
        linear(xb, h * w, cin_, weights_, bias_.data(), t, row);
#pragma omp parallel for schedule(static)
        for (int64_t oy = 0; oy < ho; ++oy) {
            const int64_t i = oy / s;
            const int py = int(oy % s);
            for (int64_t ox = 0; ox < wo; ++ox) {
                float* dst = yb + (oy * wo + ox) * cout;
                std::memcpy(dst, out_bias_.data(), size_t(cout) * sizeof(float));
            }
            for (int64_t k = 0; k < nb; ++k) {
                const Block& bl = blocks_[size_t(k)];
                const int64_t si = i + bl.di;
                if (bl.py != py || si < 0 || si >= h) continue;  // padding row: no term
                for (int64_t j = 0; j < w; ++j) {
                    const int64_t sj = j + bl.dj;
                    if (sj < 0 || sj >= w) continue;
                    const float* src = t + (si * w + sj) * row + k * cout;
                    float* dst = yb + (oy * wo + j * s + bl.px) * cout;
                    for (int64_t c = 0; c < cout; ++c) dst[c] += src[c];
                }
            }
        }
    }
}

double FusedUpConv3x3::flops(int64_t n, int64_t h, int64_t w) const {
    double adds = 0;
    for (const Block& bl : blocks_)
        adds += double(std::max<int64_t>(0, h - std::abs(bl.di))) *
                double(std::max<int64_t>(0, w - std::abs(bl.dj)));
    const double gemm = 2.0 * double(h * w) * double(blocks_.size()) * double(cout_) *
                        double(cin_);
    return double(n) * (gemm + adds * double(cout_));
}

namespace {

// Bilinear x2 with align_corners=True along one axis: output o reads inputs i0, i1
// with weights 1 - f, f.
struct Lerp {
    int64_t i0, i1;
    float f;
};
std::vector<Lerp> lerp_up2(int64_t in) {
    const int64_t out = 2 * in;
    std::vector<Lerp> t(static_cast<size_t>(out));
    for (int64_t o = 0; o < out; ++o) {
        const double src = double(o) * double(in - 1) / double(out - 1);
        const int64_t i0 = std::min<int64_t>(int64_t(src), in - 1);
        t[size_t(o)] = {i0, std::min<int64_t>(i0 + 1, in - 1), float(src - double(i0))};
    }
    return t;
}

}  // namespace

UpsampleConv3x3 UpsampleConv3x3::pack(const float* w3_oihw, const float* b3, int64_t cout,
                                      int64_t cmid, const float* w1_oi, const float* b1,
                                      int64_t cin, Precision precision) {
    NEMO_CHECK(cout > 0 && cmid > 0 && cin > 0, "UpsampleConv3x3::pack: bad shape cout ", cout,
               ", cmid ", cmid, ", cin ", cin);
    NEMO_CHECK(w1_oi || cin == cmid, "UpsampleConv3x3::pack: without a 1x1, cin ", cin,
               " must equal cmid ", cmid);
    UpsampleConv3x3 u;
    u.cin_ = cin;
    u.cout_ = cout;
    std::vector<float> w(size_t(9 * cout * cin));
    std::vector<float> kt(size_t(cout * cmid));
    u.tap_bias_.assign(size_t(9 * cout), 0.0f);
    for (int t = 0; t < 9; ++t) {
        for (int64_t o = 0; o < cout; ++o)
            for (int64_t c = 0; c < cmid; ++c) kt[size_t(o * cmid + c)] = w3_oihw[(o * cmid + c) * 9 + t];
        float* wt = w.data() + int64_t(t) * cout * cin;
        if (w1_oi)  // K_t A
            gemm(false, false, cout, cin, cmid, 1.0f, kt.data(), cmid, w1_oi, cin, 0.0f, wt, cin);
        else
            std::copy(kt.begin(), kt.end(), wt);
        if (b1)
            for (int64_t o = 0; o < cout; ++o) {
                double acc = 0;
                for (int64_t c = 0; c < cmid; ++c) acc += double(kt[size_t(o * cmid + c)]) * b1[c];
                u.tap_bias_[size_t(t * cout + o)] = float(acc);
            }
    }
    u.weights_ = PackedWeights::pack(w.data(), 9 * cout, cin, precision);
    u.bias_.assign(size_t(cout), 0.0f);
    if (b3) std::copy(b3, b3 + cout, u.bias_.begin());
    return u;
}

void UpsampleConv3x3::forward(const float* x, int64_t n, int64_t h, int64_t w, float* y,
                              Epilogue ep) const {
    NEMO_CHECK(cout_ > 0, "UpsampleConv3x3: weights not packed");
    NEMO_CHECK(n > 0 && h > 0 && w > 0, "UpsampleConv3x3: empty input [", n, ", ", h, ", ", w,
               ", ", cin_, "]");
    NEMO_CHECK(ep == Epilogue::none || ep == Epilogue::relu,
               "UpsampleConv3x3: only none or relu epilogues");
    const int64_t cout = cout_, ho = 2 * h, wo = 2 * w, row = 9 * cout;
    const std::vector<Lerp> ly = lerp_up2(h), lx = lerp_up2(w);
    float* t = scratch(h * w * row);
    for (int64_t b = 0; b < n; ++b) {
        // t[pixel, tap, :] = x[pixel] (K_t A)^T at the low resolution.
        linear(x + b * h * w * cin_, h * w, cin_, weights_, nullptr, t, row);
        float* yb = y + b * ho * wo * cout;
#pragma omp parallel
        {
            // s[j, kx, :] = sum over kernel rows ky inside the map of the y-interpolated
            // low-res values of tap (ky, kx) plus that tap's bias: the x-interpolation of a
            // constant is the constant, so each bias still counts only for taps inside.
            std::vector<float> sbuf(size_t(w * 3 * cout));
#pragma omp for schedule(static)
            for (int64_t oy = 0; oy < ho; ++oy) {
                std::fill(sbuf.begin(), sbuf.end(), 0.0f);
                for (int ky = 0; ky < 3; ++ky) {
                    const int64_t uy = oy + ky - 1;  // row of the upsampled map
                    if (uy < 0 || uy >= ho) continue;
                    const Lerp& a = ly[size_t(uy)];
                    const float* tb = tap_bias_.data() + ky * 3 * cout;
                    for (int64_t j = 0; j < w; ++j) {
                        const float* t0 = t + (a.i0 * w + j) * row + ky * 3 * cout;
                        const float* t1 = t + (a.i1 * w + j) * row + ky * 3 * cout;
                        float* sj = sbuf.data() + j * 3 * cout;
                        for (int64_t c = 0; c < 3 * cout; ++c)
                            sj[c] += tb[c] + t0[c] + a.f * (t1[c] - t0[c]);
                    }
                }
                float* yrow = yb + oy * wo * cout;
                for (int64_t ox = 0; ox < wo; ++ox) {
                    float* dst = yrow + ox * cout;
                    std::memcpy(dst, bias_.data(), size_t(cout) * sizeof(float));
                    for (int kx = 0; kx < 3; ++kx) {
                        const int64_t ux = ox + kx - 1;
                        if (ux < 0 || ux >= wo) continue;
                        const Lerp& l = lx[size_t(ux)];
                        const float* s0 = sbuf.data() + (l.i0 * 3 + kx) * cout;
                        const float* s1 = sbuf.data() + (l.i1 * 3 + kx) * cout;
                        for (int64_t c = 0; c < cout; ++c) dst[c] += s0[c] + l.f * (s1[c] - s0[c]);
                    }
                    if (ep == Epilogue::relu)
                        for (int64_t c = 0; c < cout; ++c) dst[c] = std::max(dst[c], 0.0f);
                }
            }
        }
    }
}

double UpsampleConv3x3::flops(int64_t n, int64_t h, int64_t w) const {
    const double gemm = 2.0 * double(h * w) * 9.0 * double(cout_) * double(cin_);
    // Per output row and kernel row: y-interpolation plus bias and sum of w * 3 * cout
    // values (5 flops); per output pixel and kernel column: x-interpolation and sum (4).
    const double interp = 5.0 * double(2 * h) * 3.0 * double(w * 3 * cout_) +
                          4.0 * double(4 * h * w) * 3.0 * double(cout_);
    return double(n) * (gemm + interp);
}

namespace {

// Winograd F(m, 3) matrices (Lavin & Gray): B^T [a x a], G [a x 3], A^T [m x a], a = m + 2.
struct WinogradMatrices {
    int m, a;
    const double* bt;
    const double* g;
    const double* at;
};
constexpr double kBT2[16] = {1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 1, 0, 0, 1, 0, -1};
constexpr double kG2[12] = {1, 0, 0, 0.5, 0.5, 0.5, 0.5, -0.5, 0.5, 0, 0, 1};
constexpr double kAT2[8] = {1, 1, 1, 0, 0, 1, -1, -1};
constexpr double kBT4[36] = {4, 0, -5, 0, 1, 0,  0, -4, -4, 1, 1, 0,  0, 4, -4, -1, 1, 0,
                             0, -2, -1, 2, 1, 0, 0, 2, -1, -2, 1, 0,  0, 4, 0, -5, 0, 1};
constexpr double kG4[18] = {1.0 / 4,  0,         0,          -1.0 / 6, -1.0 / 6, -1.0 / 6,
                            -1.0 / 6, 1.0 / 6,   -1.0 / 6,   1.0 / 24, 1.0 / 12, 1.0 / 6,
                            1.0 / 24, -1.0 / 12, 1.0 / 6,    0,        0,        1};
constexpr double kAT4[24] = {1, 1, 1, 1, 1, 0,  0, 1, -1, 2, -2, 0,
                             0, 1, 1, 4, 4, 0,  0, 1, -1, 8, -8, 1};

WinogradMatrices winograd_matrices(int m) {
    NEMO_CHECK(m == 2 || m == 4, "Winograd3x3: tile ", m, " (supported: 2, 4)");
    return m == 2 ? WinogradMatrices{2, 4, kBT2, kG2, kAT2} : WinogradMatrices{4, 6, kBT4, kG4, kAT4};
}

// out[r] = sum_k mat[r, k] * in[k] over vectors of len floats (rows x cols matrix, zero
// entries skipped); in[k] at in + k * stride_in, out[r] at out + r * stride_out.
void combine(const double* mat, int rows, int cols, const float* in, int64_t stride_in,
             float* out, int64_t stride_out, int64_t len) {
    for (int r = 0; r < rows; ++r) {
        float* o = out + r * stride_out;
        bool first = true;
        for (int k = 0; k < cols; ++k) {
            const float c = float(mat[r * cols + k]);
            if (c == 0.0f) continue;
            const float* x = in + k * stride_in;
            if (first)
                for (int64_t i = 0; i < len; ++i) o[i] = c * x[i];
            else
                for (int64_t i = 0; i < len; ++i) o[i] += c * x[i];
            first = false;
        }
        if (first) std::fill(o, o + len, 0.0f);
    }
}

}  // namespace

Winograd3x3 Winograd3x3::pack(const float* w_oihw, const float* bias, int64_t cout,
                              int64_t cin, int tile, Precision precision) {
    NEMO_CHECK(cout > 0 && cin > 0, "Winograd3x3::pack: bad shape [", cout, ", ", cin,
               ", 3, 3]");
    const WinogradMatrices wm = winograd_matrices(tile);
    const int a = wm.a;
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
                    gg[r][c] = wm.g[r * 3] * g[c] + wm.g[r * 3 + 1] * g[3 + c] +
                               wm.g[r * 3 + 2] * g[6 + c];
            for (int r = 0; r < a; ++r)
                for (int c = 0; c < a; ++c)
                    u[size_t(r * a + c)][size_t(o * cin + i)] =
                        float(gg[r][0] * wm.g[c * 3] + gg[r][1] * wm.g[c * 3 + 1] +
                              gg[r][2] * wm.g[c * 3 + 2]);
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
    const WinogradMatrices wm = winograd_matrices(m_);
    const int m = wm.m, a = wm.a, aa = a * a;
    const int64_t cin = cin_, cout = cout_;
    const int64_t th = (h + m - 1) / m, tw = (w + m - 1) / m, tiles = n * th * tw;
    // Tiles per pass so the transformed tiles fit a bounded scratch.
    const int64_t chunk = std::clamp<int64_t>((int64_t(1) << 22) / (aa * (cin + cout)), 1, tiles);
    float* v = scratch(aa * chunk * (cin + cout));
    float* mo = v + aa * chunk * cin;
    for (int64_t t0 = 0; t0 < tiles; t0 += chunk) {
        const int64_t nt = std::min(chunk, tiles - t0);
        // V = B^T d B per tile and channel; v[k, tile, ci] with k = row * a + col.
#pragma omp parallel
        {
            std::vector<float> d(size_t(aa * cin)), t(size_t(aa * cin));
#pragma omp for schedule(static)
            for (int64_t q = 0; q < nt; ++q) {
                const int64_t tile = t0 + q, b = tile / (th * tw), r = tile % (th * tw);
                const int64_t y0 = m * (r / tw) - 1, x0 = m * (r % tw) - 1;
                const float* img = x + b * h * w * cin;
                for (int i = 0; i < a; ++i)
                    for (int j = 0; j < a; ++j) {
                        float* dst = d.data() + (i * a + j) * cin;
                        const int64_t iy = y0 + i, ix = x0 + j;
                        if (iy < 0 || iy >= h || ix < 0 || ix >= w) {
                            std::fill(dst, dst + cin, 0.0f);
                        } else {
                            const float* src = img + (iy * w + ix) * cin;
                            if (relu_input)
                                for (int64_t c = 0; c < cin; ++c) dst[c] = std::max(src[c], 0.0f);
                            else
                                std::memcpy(dst, src, size_t(cin) * sizeof(float));
                        }
                    }
                for (int j = 0; j < a; ++j)  // t = B^T d, column j
                    combine(wm.bt, a, a, d.data() + j * cin, a * cin, t.data() + j * cin,
                            a * cin, cin);
                for (int i = 0; i < a; ++i)  // V = t B, row i
                    combine(wm.bt, a, a, t.data() + i * a * cin, cin,
                            v + (int64_t(i) * a * chunk + q) * cin, chunk * cin, cin);
            }
        }
        // The a^2 GEMMs split across the threads, one at a time each (linear() inside an
        // active parallel region runs on its calling thread): one fork instead of a^2.
#pragma omp parallel for schedule(dynamic, 1)
        for (int k = 0; k < aa; ++k)
            linear(v + k * chunk * cin, nt, cin, weights_[size_t(k)], nullptr,
                   mo + k * chunk * cout, cout);
        // Y = A^T M A, then bias, epilogue, residual.
#pragma omp parallel
        {
            std::vector<float> mt(size_t(aa * cout)), rows(size_t(m * a * cout)),
                out(size_t(m * m * cout));
#pragma omp for schedule(static)
            for (int64_t q = 0; q < nt; ++q) {
                const int64_t tile = t0 + q, b = tile / (th * tw), r = tile % (th * tw);
                const int64_t oy = m * (r / tw), ox = m * (r % tw);
                for (int k = 0; k < aa; ++k)
                    std::memcpy(mt.data() + k * cout, mo + (k * chunk + q) * cout,
                                size_t(cout) * sizeof(float));
                for (int j = 0; j < a; ++j)  // rows = A^T M, column j
                    combine(wm.at, m, a, mt.data() + j * cout, a * cout, rows.data() + j * cout,
                            a * cout, cout);
                for (int i = 0; i < m; ++i)  // out = rows A, row i
                    combine(wm.at, m, a, rows.data() + i * a * cout, cout,
                            out.data() + i * m * cout, cout, cout);
                for (int i = 0; i < m && oy + i < h; ++i)
                    for (int j = 0; j < m && ox + j < w; ++j) {
                        const int64_t pix = (b * h + oy + i) * w + ox + j;
                        const float* s = out.data() + (i * m + j) * cout;
                        float* dst = y + pix * cout;
                        const float* res = residual ? residual + pix * cout : nullptr;
                        for (int64_t o = 0; o < cout; ++o) {
                            float val = s[o] + bias_[size_t(o)];
                            if (ep == Epilogue::relu) val = std::max(val, 0.0f);
                            dst[o] = res ? val + res[o] : val;
                        }
                    }
            }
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

void conv1x1_upsample2x(const float* x, int64_t n, int64_t h, int64_t w, const PackedConv& conv,
                        float* tmp, float* y) {
    NEMO_CHECK(conv.kh() == 1 && conv.kw() == 1, "conv1x1_upsample2x: kernel ", conv.kh(), "x",
               conv.kw(), " is not 1x1");
    const int64_t cout = conv.cout();
    conv2d(x, n, h, w, conv, 1, 0, tmp);
    for (int64_t b = 0; b < n; ++b)
        upsample_bilinear2x_align_corners(tmp + b * h * w * cout, h, w, cout,
                                          y + b * 4 * h * w * cout);
}

void FusedUpConv3x3::store(PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {cin_, cout_, s_, int64_t(blocks_.size())});
    std::vector<int64_t> b;
    for (const Block& k : blocks_) b.insert(b.end(), {k.di, k.dj, k.py, k.px});
    sink.ints(key + "@blocks", std::move(b));
    sink.weights(key + "@w", weights_);
    sink.floats(key + "@bias", bias_);
    sink.floats(key + "@out_bias", out_bias_);
}

FusedUpConv3x3 FusedUpConv3x3::restore(const PackSource& source, const std::string& key) {
    const auto d = source.ints(key + "@dims", 4);
    expect_dims(d[0] > 0 && d[1] > 0 && d[2] > 0 && d[2] <= 64 && d[3] > 0 &&
                    d[3] <= 9 * d[2] * d[2],
                key, d);
    FusedUpConv3x3 f;
    f.cin_ = d[0];
    f.cout_ = d[1];
    f.s_ = int(d[2]);
    const auto b = source.ints(key + "@blocks", size_t(4 * d[3]));
    for (size_t i = 0; i < b.size(); i += 4) {
        // Offsets reach the 8 neighbours, phases lie inside the stride.
        expect_dims(std::abs(b[i]) <= 1 && std::abs(b[i + 1]) <= 1 && b[i + 2] >= 0 &&
                        b[i + 2] < f.s_ && b[i + 3] >= 0 && b[i + 3] < f.s_,
                    key + "@blocks", {b[i], b[i + 1], b[i + 2], b[i + 3]});
        f.blocks_.push_back({int(b[i]), int(b[i + 1]), int(b[i + 2]), int(b[i + 3])});
    }
    f.weights_ = source.weights(key + "@w");
    expect_shape(f.weights_, d[3] * f.cout_, f.cin_, key + "@w");
    f.bias_ = source.floats(key + "@bias", d[3] * f.cout_);
    f.out_bias_ = source.floats(key + "@out_bias", f.cout_);
    return f;
}

void UpsampleConv3x3::store(PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {cin_, cout_});
    sink.weights(key + "@w", weights_);
    sink.floats(key + "@tap_bias", tap_bias_);
    sink.floats(key + "@bias", bias_);
}

UpsampleConv3x3 UpsampleConv3x3::restore(const PackSource& source, const std::string& key) {
    const auto d = source.ints(key + "@dims", 2);
    expect_dims(d[0] > 0 && d[1] > 0, key, d);
    UpsampleConv3x3 u;
    u.cin_ = d[0];
    u.cout_ = d[1];
    u.weights_ = source.weights(key + "@w");
    expect_shape(u.weights_, 9 * u.cout_, u.cin_, key + "@w");
    u.tap_bias_ = source.floats(key + "@tap_bias", 9 * u.cout_);
    u.bias_ = source.floats(key + "@bias", u.cout_);
    return u;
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
