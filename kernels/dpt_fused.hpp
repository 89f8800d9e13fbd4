#pragma once
// Exact rewrites of DPT operator pairs that do less work than running them one by one
// (issue 9). All maps NHWC. Each equals its unfused composition up to float rounding.
#include <cstdint>
#include <vector>

#include "kernels/conv.hpp"
#include "kernels/gemm.hpp"

namespace nemo::kernels {

// y = conv3x3_p1(conv_transpose_k=s(x)): ConvTranspose2d(cin -> cmid, kernel = stride
// = s, bias) followed by Conv2d(cmid -> cout, 3x3, stride 1, zero padding 1, optional
// bias). An output pixel (s*i + py, s*j + px) of the transposed conv depends on input
// pixel (i, j) alone, so the 3x3 conv at output phase (py, px) reads input pixels
// (i + di, j + dj) with di, dj in {-1, 0, 1}, at most 2 x 2 of them. Per neighbour
// offset the phases that read it get one combined weight [cout, cin] and bias (the
// transposed conv's bias seen through the taps that land on that neighbour); a
// neighbour outside the input is the conv's zero padding, so neither its weight nor
// its bias term contributes. Per input pixel this costs (s+2)^2 * cin * cout
// multiply-adds instead of s^2 * cin * cmid + 9 * s^2 * cmid * cout.
class FusedUpConv3x3 {
public:
    FusedUpConv3x3() = default;
    // wt_iohw [cin, cmid, s, s], bt [cmid] or null; w3_oihw [cout, cmid, 3, 3], b3 [cout]
    // or null (torch layouts).
    static FusedUpConv3x3 pack(const float* wt_iohw, const float* bt, int64_t cin,
                               int64_t cmid, int s, const float* w3_oihw, const float* b3,
                               int64_t cout, Precision precision = Precision::f32);
    int64_t cin() const { return cin_; }
    int64_t cout() const { return cout_; }
    int stride() const { return s_; }
    // x [n, h, w, cin] -> y [n, s*h, s*w, cout].
    void forward(const float* x, int64_t n, int64_t h, int64_t w, float* y) const;
    // Multiply-adds * 2 of forward (the scatter adds included).
    double flops(int64_t n, int64_t h, int64_t w) const;
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(PackSink& sink, const std::string& key) const;
    static FusedUpConv3x3 restore(const PackSource& source, const std::string& key);

private:
    // One (neighbour offset, output phase) pair: output pixel (s*i + py, s*j + px)
    // receives input pixel (i + di, j + dj) through weights rows [b*cout, (b+1)*cout).
    struct Block {
        int di, dj, py, px;
    };
    std::vector<Block> blocks_;
    PackedWeights weights_;        // [blocks * cout, cin], all blocks in one GEMM
    std::vector<float> bias_;      // [blocks * cout]: transposed-conv bias through the taps
    std::vector<float> out_bias_;  // b3, or zeros
    int64_t cin_ = 0, cout_ = 0;
    int s_ = 0;
};

// y = ep(conv3x3_p1(upsample_bilinear2x_align_corners(pre(x)))), where pre is an optional
// conv1x1 (cin -> cmid, bias) or the identity (cin == cmid). Each tap t of the 3x3 conv
// is a channel map K_t followed by a shift; K_t (and the 1x1 before it) commute with the
// upsample, so y[p] = b + sum over taps t with p + t inside the upsampled map of
// up2(x * (K_t A)^T)[p + t] + K_t a: one GEMM at the low resolution with 9 * cout
// outputs instead of a 3x3 conv at four times the pixels, then nine bilinear
// interpolations of cout channels. The bias of the 1x1 passes the upsample unchanged
// (weights sum to one) and counts only for taps inside the map (zero padding).
class UpsampleConv3x3 {
public:
    UpsampleConv3x3() = default;
    // w3_oihw [cout, cmid, 3, 3], b3 [cout] or null; w1_oi [cmid, cin] and b1 [cmid] or
    // null (no 1x1; then cin must equal cmid).
    static UpsampleConv3x3 pack(const float* w3_oihw, const float* b3, int64_t cout,
                                int64_t cmid, const float* w1_oi, const float* b1, int64_t cin,
                                Precision precision = Precision::f32);
    int64_t cin() const { return cin_; }
    int64_t cout() const { return cout_; }
    // x [n, h, w, cin] -> y [n, 2h, 2w, cout]; ep is none or relu.
    void forward(const float* x, int64_t n, int64_t h, int64_t w, float* y,
                 Epilogue ep = Epilogue::none) const;
    double flops(int64_t n, int64_t h, int64_t w) const;
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(PackSink& sink, const std::string& key) const;
    static UpsampleConv3x3 restore(const PackSource& source, const std::string& key);

private:
    PackedWeights weights_;        // [9 * cout, cin]: tap-major rows K_t A
    std::vector<float> tap_bias_;  // [9 * cout]: K_t a (zeros without a 1x1 bias)
    std::vector<float> bias_;      // b3, or zeros
    int64_t cin_ = 0, cout_ = 0;
};

// Conv2d 3x3, stride 1, zero padding 1 by Winograd F(m x m, 3x3), m = 2 or 4: per
// m x m output tile, (m+2)^2 products of transformed input tiles with transformed
// weights ((m+2)^2 GEMMs over all tiles) replace 9 m^2: 2.25x (m = 2) or 4x (m = 4)
// fewer multiply-adds. Exact in real arithmetic; the float error grows with m (points
// 0, +-1 for m = 2; 0, +-1, +-2 for m = 4), see the unit test and the golden stages.
// y = ep(conv(relu_input ? relu(x) : x) + bias) + residual (the DPT residual unit's
// pattern); residual [n, h, w, cout] or null.
class Winograd3x3 {
public:
    Winograd3x3() = default;
    // w_oihw [cout, cin, 3, 3], bias [cout] or null (torch layout); tile m = 2 or 4.
    static Winograd3x3 pack(const float* w_oihw, const float* bias, int64_t cout, int64_t cin,
                            int tile, Precision precision = Precision::f32);
    int64_t cin() const { return cin_; }
    int64_t cout() const { return cout_; }
    int tile() const { return m_; }
    // x [n, h, w, cin] -> y [n, h, w, cout]; ep is none or relu; y must not alias x.
    void forward(const float* x, int64_t n, int64_t h, int64_t w, float* y,
                 Epilogue ep = Epilogue::none, bool relu_input = false,
                 const float* residual = nullptr) const;
    double flops(int64_t n, int64_t h, int64_t w) const;
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(PackSink& sink, const std::string& key) const;
    static Winograd3x3 restore(const PackSource& source, const std::string& key);

private:
    std::vector<PackedWeights> weights_;  // (m+2)^2 transformed kernels [cout, cin]
    std::vector<float> bias_;             // [cout], zeros if none
    int64_t cin_ = 0, cout_ = 0;
    int m_ = 0;
};

// y = conv1x1(upsample_bilinear2x_align_corners(x)), computed as the upsample of the
// 1x1 conv: bilinear weights sum to one, so the two commute exactly (bias included)
// and the conv runs at a quarter of the pixels. x [n, h, w, cin] -> y [n, 2h, 2w, cout];
// tmp holds n*h*w*cout floats.
void conv1x1_upsample2x(const float* x, int64_t n, int64_t h, int64_t w, const PackedConv& conv,
                        float* tmp, float* y);

}  // namespace nemo::kernels
