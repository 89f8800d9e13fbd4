// Exact fused DPT operators; see dpt_fused.hpp for the algebra.
#include "nets/dpt_fused.hpp"

#include <algorithm>
#include <cstdlib>
#include <map>
#include <tuple>

#include "core/error.hpp"
#include "kernels/packed_io.hpp"
#include "kernels/resample.hpp"
#include "kernels/scratch.hpp"

namespace nemo::nets {

using kernels::Epilogue;
using kernels::PackedWeights;
using kernels::PackedConv;
using kernels::PackSink;
using kernels::PackSource;
using kernels::Precision;
using kernels::expect_dims;
using kernels::expect_shape;
using kernels::gemm;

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
    const int64_t s = s_, row = int64_t(blocks_.size()) * cout_;
    float* t = kernels::scratch(kernels::Scratch::fused, size_t(h * w * row));
    for (int64_t b = 0; b < n; ++b) {
        // t[pixel, block, :] = x[pixel] * M_block^T + bias_block, for every input pixel.
        kernels::linear(x + b * h * w * cin_, h * w, cin_, weights_, bias_.data(), t, row);
        kernels::phase_scatter_add(t, h, w, cout_, s_, blocks_, out_bias_.data(),
                                   y + b * h * s * w * s * cout_);
    }
}

double FusedUpConv3x3::flops(int64_t n, int64_t h, int64_t w) const {
    double adds = 0;
    for (const kernels::PhaseTerm& bl : blocks_)
        adds += double(std::max<int64_t>(0, h - std::abs(bl.di))) *
                double(std::max<int64_t>(0, w - std::abs(bl.dj)));
    const double gemm = 2.0 * double(h * w) * double(blocks_.size()) * double(cout_) *
                        double(cin_);
    return double(n) * (gemm + adds * double(cout_));
}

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
    const int64_t row = 9 * cout_;
    float* t = kernels::scratch(kernels::Scratch::fused, size_t(h * w * row));
    for (int64_t b = 0; b < n; ++b) {
        // t[pixel, tap, :] = x[pixel] (K_t A)^T at the low resolution.
        kernels::linear(x + b * h * w * cin_, h * w, cin_, weights_, nullptr, t, row);
        kernels::upsample2x_tap_sum3x3(t, h, w, cout_, tap_bias_.data(), bias_.data(), ep,
                                       y + b * 4 * h * w * cout_);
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

void conv1x1_upsample2x(const float* x, int64_t n, int64_t h, int64_t w, const PackedConv& conv,
                        float* tmp, float* y) {
    // An activation would not commute with the upsample.
    NEMO_CHECK(conv.kh() == 1 && conv.kw() == 1 && conv.params().stride == 1 &&
                   conv.params().pad == 0 && conv.params().act == Epilogue::none,
               "conv1x1_upsample2x: kernel ", conv.kh(), "x", conv.kw(),
               " is not a 1x1 conv without activation");
    const int64_t cout = conv.cout();
    kernels::conv2d(x, n, h, w, conv, tmp);
    for (int64_t b = 0; b < n; ++b)
        kernels::upsample_bilinear2x_align_corners(tmp + b * h * w * cout, h, w, cout,
                                                   y + b * 4 * h * w * cout);
}

void FusedUpConv3x3::store(PackSink& sink, const std::string& key) const {
    sink.ints(key + "@dims", {cin_, cout_, s_, int64_t(blocks_.size())});
    std::vector<int64_t> b;
    for (const kernels::PhaseTerm& k : blocks_) b.insert(b.end(), {k.di, k.dj, k.py, k.px});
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

}  // namespace nemo::nets
