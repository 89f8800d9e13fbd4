// DPT head, linear head and postprocess (reference-model.md 7.3-7.5), NHWC throughout.
// Two exact rewrites make the head cheaper than the published order (issue 9):
//   act_1 / act_2: conv1x1, then ConvTranspose(k=s) + scratch.layerK_rn as one
//                  FusedUpConv3x3 (nets/dpt_fused.hpp; the transposed conv's output
//                  never exists);
//   refinenetK:    out_conv before the bilinear x2 (they commute), a quarter of the pixels.
#include "nets/dpt.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "core/error.hpp"
#include "kernels/resample.hpp"

namespace nemo::nets {

namespace {

using kernels::ConvParams;
using kernels::Epilogue;
using kernels::PackedConv;

// Largest intermediate map of one forward chunk, in floats (bounds memory for big batches).
constexpr int64_t kChunkFloats = int64_t(1) << 24;  // 64 MB

// A restored operator must have the sizes the checkpoint's would have (-1: any).
void check_dims(const weights::Loader& l, const std::string& name, int64_t cout, int64_t want_cout,
                int64_t cin, int64_t want_cin) {
    NEMO_CHECK((want_cout < 0 || cout == want_cout) && (want_cin < 0 || cin == want_cin),
               l.file().path(), ": packed operator ", name, " is [", cout, ", ", cin,
               "], expected [", want_cout, ", ", want_cin, "]");
}

// The head's products stay float under int8 (kernels::float_precision), but for the fused
// upsampling convolutions: the bundled model's pts3d error against f32 went from 2.7e-2 to
// 7.7e-2 with patch_linear in int8, to 3.4e-2 with head.0 / head.2 (docs/performance.md,
// "int8"); with the fused upsampling convolutions it stayed 2.7e-2.
kernels::Precision head_precision(const weights::Loader& l) {
    return kernels::float_precision(l.precision());
}

PackedConv take_conv(weights::Loader& l, const std::string& name, int64_t cout, int64_t cin,
                     int k, bool bias, ConvParams params = {}) {
    PackedConv c = l.packed<PackedConv>(name, [&] {
        const Tensor w = l.take_view(name + ".weight", {cout, cin, k, k});
        const Tensor b = bias ? l.take(name + ".bias", {w.size(0)}) : Tensor();
        return PackedConv::pack(w.data(), bias ? b.data() : nullptr, w.size(0), w.size(1), k, k,
                                params, head_precision(l));
    });
    check_dims(l, name, c.cout(), cout, c.cin(), cin);
    const ConvParams& p = c.params();
    NEMO_CHECK(c.kh() == k && c.kw() == k && c.has_bias() == bias && p.stride == params.stride &&
                   p.pad == params.pad && p.act == params.act,
               l.file().path(), ": packed conv ", name, " is not a ", k, "x", k, " conv",
               bias ? " with bias" : "", " of stride ", params.stride, ", pad ", params.pad,
               " and its activation");
    return c;
}

// Output width of a conv weight [cout, cin, k, k] in the file, or 1 if it is missing or
// malformed (then take() records the problem and later shapes simply mismatch too).
int64_t file_dim(const weights::Loader& l, const std::string& name, int axis) {
    const auto shape = l.shape(name);
    return shape && int64_t(shape->size()) > axis ? (*shape)[size_t(axis)] : 1;
}

void check_mode(const weights::OutputMode& m, bool depth, const std::string& source) {
    const bool ok = depth ? (m.name == "tanh" || m.name == "linear" || m.name == "square" ||
                             m.name == "exp")
                          : (m.name == "tanh" || m.name == "exp" || m.name == "sigmoid");
    NEMO_CHECK(ok, source, ": unknown ", depth ? "dpt_depth_mode" : "dpt_conf_mode", " '",
               m.name, "' (expected ",
               depth ? "tanh, linear, square or exp" : "tanh, exp or sigmoid", ")");
}

// y = act(conv(relu_input ? relu(x) : x) + bias) + residual.
Tensor conv(const Tensor& x, const PackedConv& c, const Tensor* residual = nullptr,
            bool relu_input = false) {
    const int64_t n = x.size(0), h = x.size(1), w = x.size(2);
    NEMO_CHECK(x.size(3) == c.cin(), "DPT conv: input ", x.shape_str(), " has ", x.size(3),
               " channels, the weights expect ", c.cin());
    Tensor y = Tensor::empty({n, c.out_h(h), c.out_w(w), c.cout()});
    kernels::conv2d(x.data(), n, h, w, c, y.data(), residual ? residual->data() : nullptr,
                    relu_input);
    return y;
}

Tensor add(const Tensor& a, const Tensor& b) {
    NEMO_CHECK(a.numel() == b.numel(), "DPT fusion: maps ", a.shape_str(), " and ",
               b.shape_str(), " differ");
    Tensor y = Tensor::empty(a.shape_span());
    const float* pa = a.data();
    const float* pb = b.data();
    float* py = y.data();
    for (int64_t i = 0; i < a.numel(); ++i) py[i] = pa[i] + pb[i];
    return y;
}

// Copies a chunk's map [n, ...] into rows [b0, b0 + n) of a trace tensor.
void store(Tensor& dst, const std::vector<int64_t>& full_shape, int64_t b0, const Tensor& src) {
    if (!dst.defined()) dst = Tensor::empty(full_shape);
    std::memcpy(dst.data() + b0 * (dst.numel() / dst.size(0)), src.data(),
                size_t(src.numel()) * sizeof(float));
}

std::vector<int64_t> with_batch(const Tensor& t, int64_t batch) {
    std::vector<int64_t> s = t.shape();
    s[0] = batch;
    return s;
}

// Re-tiles [n, g*P, g*P, C] from blocks: out[b, P*bi + py, P*bj + px, c] =
// blocks[(b*g + bi)*g + bj, (py*P + px)*C + c] (the pixel shuffle / fold of the head).
void place_blocks(const float* blocks, int64_t n, int64_t g, int64_t p, int64_t c, float* out) {
    const int64_t s = g * p, run = p * c;
    for (int64_t b = 0; b < n; ++b)
        for (int64_t bi = 0; bi < g; ++bi)
            for (int64_t bj = 0; bj < g; ++bj) {
                const float* src = blocks + ((b * g + bi) * g + bj) * p * run;
                for (int64_t py = 0; py < p; ++py)
                    std::memcpy(out + ((b * s + bi * p + py) * s + bj * p) * c, src + py * run,
                                size_t(run) * sizeof(float));
            }
}

void check_tokens(std::span<const Tensor> token_maps, size_t need, int64_t g, int64_t dim,
                  const char* head) {
    NEMO_CHECK(token_maps.size() >= need, head, ": needs ", need, " token maps, got ",
               token_maps.size());
    NEMO_CHECK(g > 0, head, ": token grid side ", g);
    for (size_t k = 0; k < token_maps.size(); ++k) {
        const Tensor& t = token_maps[k];
        NEMO_CHECK(t.defined() && t.dim() == 3 && t.size(1) == g * g && t.size(2) == dim &&
                       t.size(0) == token_maps[0].size(0),
                   head, ": token map ", k, " has shape ", t.defined() ? t.shape_str() : "[]",
                   ", expected [", token_maps[0].size(0), ", ", g * g, ", ", dim, "]");
    }
}

}  // namespace

// ---------------------------------------------------------------------------------------
// Postprocess (channel k is used only when the head has more than k channels).

DecodedMaps postprocess(const Tensor& raw, const weights::OutputMode& depth_mode,
                        const weights::OutputMode& conf_mode) {
    NEMO_CHECK(raw.defined() && raw.dim() == 4 && raw.size(3) >= 3,
               "postprocess: raw map must be [B, H, W, C >= 3], got ",
               raw.defined() ? raw.shape_str() : "[]");
    check_mode(depth_mode, true, "postprocess");
    check_mode(conf_mode, false, "postprocess");
    const int64_t b = raw.size(0), h = raw.size(1), w = raw.size(2), c = raw.size(3);
    const int64_t pixels = b * h * w;
    const double inf = std::numeric_limits<double>::infinity();

    DecodedMaps m;
    m.pts3d = Tensor::empty({b, h, w, 3});
    const float* x = raw.data();
    {
        const std::string& mode = depth_mode.name;
        const double lo = depth_mode.vmin, hi = depth_mode.vmax;
        const bool clip = !(lo == -inf && hi == inf);
        float* out = m.pts3d.data();
        for (int64_t p = 0; p < pixels; ++p) {
            const float* v = x + p * c;
            float* o = out + p * 3;
            if (mode == "tanh" || mode == "linear") {
                for (int i = 0; i < 3; ++i) {
                    double t = mode == "tanh" ? std::tanh(double(v[i])) : double(v[i]);
                    if (clip) t = std::min(std::max(t, lo), hi);
                    o[i] = float(t);
                }
            } else {
                // Direction times a function of the norm; the norm is clamped only as divisor.
                const double d = std::sqrt(double(v[0]) * v[0] + double(v[1]) * v[1] +
                                           double(v[2]) * v[2]);
                const double f = (mode == "square" ? d * d : std::expm1(d)) / std::max(d, 1e-8);
                for (int i = 0; i < 3; ++i) o[i] = float(double(v[i]) * f);
            }
        }
    }
    auto channel = [&](int k, auto f) {
        Tensor t = Tensor::empty({b, h, w});
        float* o = t.data();
        for (int64_t p = 0; p < pixels; ++p) o[p] = float(f(double(x[p * c + k])));
        return t;
    };
    const double cmin = conf_mode.vmin, cmax = conf_mode.vmax;
    auto conf = [&](double v) {
        if (conf_mode.name == "tanh") return std::min(cmin + 0.5 * (1.0 + std::tanh(v)), cmax);
        if (conf_mode.name == "exp") return cmin + std::min(std::exp(v), cmax - cmin);
        return (cmax - cmin) / (1.0 + std::exp(-v)) + cmin;  // sigmoid
    };
    auto sigmoid = [](double v) { return 1.0 / (1.0 + std::exp(-v)); };
    // torch softplus (threshold 20), clamped to [0, 3].
    auto depth_scaled = [](double v) {
        return std::min(std::max(v > 20.0 ? v : std::log1p(std::exp(v)), 0.0), 3.0);
    };
    if (c > 3) m.conf = channel(3, conf);
    if (c > 4) m.depth_scaled = channel(4, depth_scaled);
    if (c > 5) m.depth_scaled_conf = channel(5, conf);
    if (c > 6) m.mask = channel(6, sigmoid);
    if (c > 7) m.mask_full = channel(7, sigmoid);
    return m;
}

// ---------------------------------------------------------------------------------------
// DPT head

DptHead DptHead::load(weights::Loader& l, const std::string& prefix,
                      const weights::ModelConfig& config) {
    const std::string p = prefix + "dpt.";
    check_mode(config.dpt_depth_mode, true, "model config");
    check_mode(config.dpt_conf_mode, false, "model config");
    DptHead h;
    h.depth_mode_ = config.dpt_depth_mode;
    h.conf_mode_ = config.dpt_conf_mode;
    // Widths from the tensors: d (token width), F (features), head widths, C.
    const int64_t d = file_dim(l, p + "act_1_prescale.0.weight", 0);
    const int64_t f = file_dim(l, p + "scratch.layer1_rn.weight", 0);
    h.dim_ = d;
    h.features_ = f;

    h.prescale_[0].proj = take_conv(l, p + "act_1_prescale.0", d, d, 1, true);
    h.prescale_[1].proj = take_conv(l, p + "act_2_prescale.0", d, d, 1, true);
    h.prescale_[2].proj = take_conv(l, p + "act_3_prescale.0", d, d, 1, true);
    h.prescale_[3].proj = take_conv(l, p + "act_4_prescale.0", d, d, 1, true);
    h.prescale_[3].down = take_conv(l, p + "act_4_prescale.1", d, d, 3, true, {2, 1});
    const int strides[2] = {4, 2};
    auto rn_name = [&](int k) { return p + "scratch.layer" + std::to_string(k + 1) + "_rn"; };
    for (int k = 2; k < 4; ++k)  // layer1_rn / layer2_rn are folded into fused_up_ below
        h.layer_rn_[size_t(k - 2)] = take_conv(l, rn_name(k), f, d, 3, false, {1, 1});
    for (int k = 0; k < 2; ++k) {
        const int s = strides[k];
        const std::string name = p + "act_" + std::to_string(k + 1) + "_prescale.1";
        auto up = [&] {
            return std::make_pair(l.take_view(name + ".weight", {d, d, s, s}),
                                  l.take(name + ".bias", {d}));
        };
        h.prescale_[size_t(k)].up = l.packed<kernels::PackedConvTranspose>(name, [&] {
            const auto [w, b] = up();
            return kernels::PackedConvTranspose::pack(w.data(), b.data(), d, d, s, head_precision(l));
        });
        check_dims(l, name, h.prescale_[size_t(k)].up.cout(), d, h.prescale_[size_t(k)].up.cin(),
                   d);
        const std::string fused = name + "+" + rn_name(k);
        h.fused_up_[size_t(k)] = l.packed<FusedUpConv3x3>(fused, [&] {
            const auto [w, b] = up();
            const Tensor rn = l.take_view(rn_name(k) + ".weight", {f, d, 3, 3});
            // int8 under int8: the one head product that it costs no accuracy (measured).
            return FusedUpConv3x3::pack(w.data(), b.data(), d, d, s, rn.data(), nullptr, f,
                                        l.precision());
        });
        check_dims(l, fused, h.fused_up_[size_t(k)].cout(), f, h.fused_up_[size_t(k)].cin(), d);
        NEMO_CHECK(h.prescale_[size_t(k)].up.k() == s && h.fused_up_[size_t(k)].stride() == s,
                   l.file().path(), ": packed ", name, " does not have stride ", s);
    }
    // A residual unit's conv1 is followed by a ReLU.
    constexpr ConvParams kUnitConv1{1, 1, Epilogue::relu};
    for (int k = 0; k < 4; ++k) {
        const std::string rn = p + "scratch.refinenet" + std::to_string(k + 1) + ".";
        Fusion& fu = h.refinenet_[size_t(k)];
        fu.has_unit1 = k != 3;  // refinenet4 has no resConfUnit1
        if (fu.has_unit1) {
            fu.unit1.conv1 = take_conv(l, rn + "resConfUnit1.conv1", f, f, 3, true, kUnitConv1);
            fu.unit1.conv2 = take_conv(l, rn + "resConfUnit1.conv2", f, f, 3, true, {1, 1});
        }
        fu.unit2.conv1 = take_conv(l, rn + "resConfUnit2.conv1", f, f, 3, true, kUnitConv1);
        fu.unit2.conv2 = take_conv(l, rn + "resConfUnit2.conv2", f, f, 3, true, {1, 1});
        fu.out_conv = take_conv(l, rn + "out_conv", f, f, 1, true);
    }
    {
        // head.0 after refinenet1's out_conv and the x2 upsampling, as one operator.
        const std::string rn1 = p + "scratch.refinenet1.out_conv";
        h.head0_ = l.packed<UpsampleConv3x3>(rn1 + "+" + p + "head.0", [&] {
            const Tensor w0 = l.take_view(p + "head.0.weight", {-1, f, 3, 3});
            const Tensor b0 = l.take(p + "head.0.bias", {w0.size(0)});
            const Tensor wo = l.take_view(rn1 + ".weight", {f, f, 1, 1});
            const Tensor bo = l.take(rn1 + ".bias", {f});
            return UpsampleConv3x3::pack(w0.data(), b0.data(), w0.size(0), f, wo.data(), bo.data(),
                                         f, head_precision(l));
        });
        check_dims(l, p + "head.0", h.head0_.cout(), -1, h.head0_.cin(), f);
        const int64_t c0 = h.head0_.cout();
        h.head2_ = l.packed<UpsampleConv3x3>(p + "head.2", [&] {
            const Tensor w2 = l.take_view(p + "head.2.weight", {-1, c0, 3, 3});
            const Tensor b2 = l.take(p + "head.2.bias", {w2.size(0)});
            return UpsampleConv3x3::pack(w2.data(), b2.data(), w2.size(0), c0, nullptr, nullptr,
                                         c0, head_precision(l));
        });
        check_dims(l, p + "head.2", h.head2_.cout(), -1, h.head2_.cin(), c0);
    }
    h.head4_ = take_conv(l, p + "head.4", -1, h.head2_.cout(), 1, true);
    const int64_t c = h.head4_.cout();
    h.channels_ = c;

    const int64_t ps = config.patch_size;
    const int64_t rows = file_dim(l, p + "patch_linear.weight", 0);
    NEMO_CHECK(ps > 0 && rows == c * ps * ps, p, "patch_linear.weight has ", rows,
               " rows, expected C * P * P = ", c, " * ", ps, " * ", ps, " (C from head.4, P = ",
               "patch_size of the config)");
    h.patch_ = ps;
    // Permute to channels-last order on both sides: input (row, col, c) of the 16 x 16
    // block, output (py, px, c) of the P x P block, so gather and scatter copy whole runs.
    // Output row q * c + oc comes from checkpoint row oc * ps * ps + q.
    auto src_row = [&](int64_t dst_row) { return dst_row % c * ps * ps + dst_row / c; };
    h.patch_linear_ = l.packed<kernels::PackedWeights>(p + "patch_linear.weight", [&] {
        const Tensor pw = l.take_view(p + "patch_linear.weight", {rows, c * 256});
        std::vector<float> wperm(size_t(rows * c * 256));
        for (int64_t dst = 0; dst < rows; ++dst)
            for (int64_t ic = 0; ic < c; ++ic)
                for (int64_t r = 0; r < 256; ++r)
                    wperm[size_t(dst * c * 256 + r * c + ic)] =
                        pw.data()[src_row(dst) * c * 256 + ic * 256 + r];
        return kernels::PackedWeights::pack(wperm.data(), rows, c * 256, head_precision(l));
    });
    check_dims(l, p + "patch_linear.weight", h.patch_linear_.n(), rows, h.patch_linear_.k(),
               c * 256);
    h.patch_linear_bias_ = l.packed<std::vector<float>>(p + "patch_linear.bias", [&] {
        const Tensor pb = l.take(p + "patch_linear.bias", {rows});
        std::vector<float> b(static_cast<size_t>(rows));
        for (int64_t dst = 0; dst < rows; ++dst) b[size_t(dst)] = pb.data()[src_row(dst)];
        return b;
    });
    check_dims(l, p + "patch_linear.bias", int64_t(h.patch_linear_bias_.size()), rows, 1, 1);
    return h;
}

Tensor DptHead::forward_raw(std::span<const Tensor> token_maps, int64_t g,
                            DptTrace* trace) const {
    check_tokens(token_maps, 4, g, dim_, "DptHead");
    NEMO_CHECK(g % 2 == 0, "DptHead: token grid side ", g,
               " must be even (act_4 halves it and refinenet4 doubles it back)");
    const int64_t batch = token_maps[0].size(0), s = g * patch_, c = channels_;
    const int64_t big = 256 * g * g * std::max(head0_.cout(), features_);
    const int64_t chunk = std::clamp<int64_t>(chunk_ > 0 ? chunk_ : kChunkFloats / big, 1, batch);
    Tensor raw = Tensor::empty({batch, s, s, c});

    // u(x) = conv2(relu(conv1(relu(x)))) + residual (residual = x unless given).
    auto unit = [&](const ResidualUnit& u, const Tensor& x, const Tensor& residual) {
        return conv(conv(x, u.conv1, nullptr, true), u.conv2, &residual);
    };
    // refinenet: out_conv(up2(r)) with r = u2(p + u1(s)); fusion_r gives r.
    auto fusion_r = [&](const Fusion& fu, const Tensor* prev, const Tensor& skip) {
        const Tensor r = fu.has_unit1 ? unit(fu.unit1, skip, add(*prev, skip)) : skip;
        return unit(fu.unit2, r, r);
    };
    // out_conv(up2(r)), out_conv applied before the upsample.
    auto out_up = [](const Fusion& fu, const Tensor& r) {
        const int64_t n = r.size(0), h = r.size(1), w = r.size(2);
        Tensor tmp = Tensor::empty({n, h, w, fu.out_conv.cout()});
        Tensor y = Tensor::empty({n, 2 * h, 2 * w, fu.out_conv.cout()});
        conv1x1_upsample2x(r.data(), n, h, w, fu.out_conv, tmp.data(), y.data());
        return y;
    };
    auto up_conv = [](const UpsampleConv3x3& u, const Tensor& x, Epilogue ep) {
        const int64_t n = x.size(0), h = x.size(1), w = x.size(2);
        Tensor y = Tensor::empty({n, 2 * h, 2 * w, u.cout()});
        u.forward(x.data(), n, h, w, y.data(), ep);
        return y;
    };

    for (int64_t b0 = 0; b0 < batch; b0 += chunk) {
        const int64_t n = std::min(chunk, batch - b0);
        std::array<Tensor, 4> x, act, rn;
        for (size_t k = 0; k < 4; ++k)
            x[k] = token_maps[k].slice(b0, b0 + n).reshape({n, g, g, dim_});
        for (size_t k = 0; k < 2; ++k) {
            const int st = fused_up_[k].stride();
            const Tensor z = conv(x[k], prescale_[k].proj);
            rn[k] = Tensor::empty({n, st * g, st * g, features_});
            fused_up_[k].forward(z.data(), n, g, g, rn[k].data());
            if (trace) {  // the fused operator never forms act_k; the trace computes it
                act[k] = Tensor::empty({n, st * g, st * g, dim_});
                kernels::conv_transpose(z.data(), n, g, g, prescale_[k].up, act[k].data());
            }
        }
        act[2] = conv(x[2], prescale_[2].proj);
        rn[2] = conv(act[2], layer_rn_[0]);
        act[3] = conv(conv(x[3], prescale_[3].proj), prescale_[3].down);
        rn[3] = conv(act[3], layer_rn_[1]);

        std::array<Tensor, 4> path;
        path[3] = out_up(refinenet_[3], fusion_r(refinenet_[3], nullptr, rn[3]));
        for (int k = 2; k >= 1; --k)
            path[size_t(k)] = out_up(refinenet_[size_t(k)],
                                     fusion_r(refinenet_[size_t(k)], &path[size_t(k + 1)],
                                              rn[size_t(k)]));
        // path_1 itself is only formed for the trace: head0_ starts from r1.
        const Tensor r1 = fusion_r(refinenet_[0], &path[1], rn[0]);
        if (trace) path[0] = out_up(refinenet_[0], r1);
        const Tensor h0 = up_conv(head0_, r1, Epilogue::none);
        const Tensor head = conv(up_conv(head2_, h0, Epilogue::relu), head4_);

        // patch_linear over the g x g blocks of 16 x 16 pixels.
        const int64_t hs = head.size(1), run = 16 * c;
        Tensor blocks = Tensor::empty({n * g * g, 256 * c});
        for (int64_t b = 0; b < n; ++b)
            for (int64_t bi = 0; bi < g; ++bi)
                for (int64_t bj = 0; bj < g; ++bj) {
                    float* dst = blocks.data() + ((b * g + bi) * g + bj) * 256 * c;
                    for (int64_t r = 0; r < 16; ++r)
                        std::memcpy(dst + r * run,
                                    head.data() + ((b * hs + bi * 16 + r) * hs + bj * 16) * c,
                                    size_t(run) * sizeof(float));
                }
        Tensor out = Tensor::empty({n * g * g, patch_linear_.n()});
        kernels::linear(blocks.data(), n * g * g, 256 * c, patch_linear_,
                        patch_linear_bias_.data(), out.data(), patch_linear_.n());
        place_blocks(out.data(), n, g, patch_, c, raw.data() + b0 * s * s * c);

        if (trace) {
            for (size_t k = 0; k < 4; ++k) {
                store(trace->act[k], with_batch(act[k], batch), b0, act[k]);
                store(trace->layer_rn[k], with_batch(rn[k], batch), b0, rn[k]);
                store(trace->path[k], with_batch(path[k], batch), b0, path[k]);
            }
            store(trace->head, with_batch(head, batch), b0, head);
        }
    }
    return raw;
}

DecodedMaps DptHead::forward(std::span<const Tensor> token_maps, int64_t g) const {
    return postprocess(forward_raw(token_maps, g), depth_mode_, conf_mode_);
}

double DptHead::flops(int64_t batch, int64_t g) const {
    const int64_t n = batch, g2 = g / 2 + g % 2;
    double total = 0;
    for (size_t k = 0; k < 2; ++k)
        total += prescale_[k].proj.flops(n, g, g) + fused_up_[k].flops(n, g, g);
    total += prescale_[2].proj.flops(n, g, g) + layer_rn_[0].flops(n, g, g);
    total += prescale_[3].proj.flops(n, g, g) +
             prescale_[3].down.flops(n, g, g) +
             layer_rn_[1].flops(n, g2, g2);
    // refinenetK runs at side g2 * 2^(3-K) (refinenet4 at g2) and doubles it.
    const double f = double(features_);
    for (int k = 3; k >= 0; --k) {
        const Fusion& fu = refinenet_[size_t(k)];
        const int64_t side = g2 << (3 - k);
        const double px = double(n * side * side);
        const int units = fu.has_unit1 ? 2 : 1;
        total += units * (fu.unit2.conv1.flops(n, side, side) + px * f +  // relu of the input
                          fu.unit2.conv2.flops(n, side, side));
        if (fu.has_unit1) total += px * f;  // p + s
        if (k == 0) continue;               // refinenet1's out_conv + upsample: in head0_
        total += fu.out_conv.flops(n, side, side) + 4 * px * f * 6;  // 3 lerps
    }
    // head0_ from r1 (side 4g, out_conv folded in), head2_ from head.0's output (side 8g).
    total += head0_.flops(n, 4 * g, 4 * g) + head2_.flops(n, 8 * g, 8 * g) +
             head4_.flops(n, 16 * g, 16 * g);
    total += 2.0 * double(n * g * g) * double(patch_linear_.n()) * double(patch_linear_.k());
    return total;
}

// ---------------------------------------------------------------------------------------
// Linear head

LinearHead LinearHead::load(weights::Loader& l, const std::string& prefix,
                            const weights::ModelConfig& config) {
    LinearHead h;
    h.patch_ = config.patch_size;
    NEMO_CHECK(h.patch_ > 0, "model config: patch_size ", h.patch_);
    const std::string wname = prefix + "proj.weight", bname = prefix + "proj.bias";
    const int64_t rows = file_dim(l, wname, 0), pp = h.patch_ * h.patch_;
    NEMO_CHECK(rows % pp == 0 && rows / pp >= 3, prefix, "proj.weight has ", rows,
               " rows, expected (3 or 4) * P * P with P = ", h.patch_);
    h.dim_ = file_dim(l, wname, 1);
    h.channels_ = rows / pp;
    // Rows (c, py, px) -> (py, px, c) so each P x P block is written channels last:
    // output row q * C + c comes from checkpoint row c * pp + q.
    auto src_row = [&](int64_t dst) { return dst % h.channels_ * pp + dst / h.channels_; };
    h.proj_ = l.packed<kernels::PackedWeights>(wname, [&] {
        const Tensor w = l.take_view(wname, {rows, h.dim_});
        std::vector<float> wperm(size_t(rows * h.dim_));
        for (int64_t dst = 0; dst < rows; ++dst)
            std::memcpy(wperm.data() + dst * h.dim_, w.data() + src_row(dst) * h.dim_,
                        size_t(h.dim_) * sizeof(float));
        return kernels::PackedWeights::pack(wperm.data(), rows, h.dim_, head_precision(l));
    });
    check_dims(l, wname, h.proj_.n(), rows, h.proj_.k(), h.dim_);
    h.bias_ = l.packed<std::vector<float>>(bname, [&] {
        const Tensor b = l.take(bname, {rows});
        std::vector<float> v(static_cast<size_t>(rows));
        for (int64_t dst = 0; dst < rows; ++dst) v[size_t(dst)] = b.data()[src_row(dst)];
        return v;
    });
    check_dims(l, bname, int64_t(h.bias_.size()), rows, 1, 1);
    return h;
}

Tensor LinearHead::forward_raw(std::span<const Tensor> token_maps, int64_t g) const {
    check_tokens(token_maps, 1, g, dim_, "LinearHead");
    const Tensor& t = token_maps.back();
    const int64_t batch = t.size(0), s = g * patch_;
    Tensor out = Tensor::empty({batch * g * g, proj_.n()});
    kernels::linear(t.data(), batch * g * g, dim_, proj_, bias_.data(), out.data(), proj_.n());
    Tensor raw = Tensor::empty({batch, s, s, channels_});
    place_blocks(out.data(), batch, g, patch_, channels_, raw.data());
    return raw;
}

DecodedMaps LinearHead::forward(std::span<const Tensor> token_maps, int64_t g) const {
    // The published linear head fixes its modes whatever the config says.
    return postprocess(forward_raw(token_maps, g), {"tanh", -1.0, 1.0}, {"tanh", 1.0, 2.0});
}

double LinearHead::flops(int64_t batch, int64_t g) const {
    return 2.0 * double(batch * g * g) * double(proj_.n()) * double(proj_.k());
}

}  // namespace nemo::nets
