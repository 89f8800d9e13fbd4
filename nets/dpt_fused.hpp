#pragma once
// Exact rewrites of DPT operator pairs that do less work than running them one by one
// (issue 9), made at pack time from the checkpoint's weights and stored in pre-packed
// files like any packed operator. Their run-time loops are generic kernels (a GEMM, then
// kernels::phase_scatter_add or kernels::upsample2x_tap_sum3x3). All maps NHWC. Each
// equals its unfused composition up to float rounding.
#include <cstdint>
#include <string>
#include <vector>

#include "kernels/conv.hpp"
#include "kernels/gemm.hpp"

namespace nemo::nets {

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
                               int64_t cout,
                               kernels::Precision precision = kernels::Precision::f32);
    int64_t cin() const { return cin_; }
    int64_t cout() const { return cout_; }
    int stride() const { return s_; }
    // x [n, h, w, cin] -> y [n, s*h, s*w, cout].
    void forward(const float* x, int64_t n, int64_t h, int64_t w, float* y) const;
    // Multiply-adds * 2 of forward (the scatter adds included).
    double flops(int64_t n, int64_t h, int64_t w) const;
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(kernels::PackSink& sink, const std::string& key) const;
    static FusedUpConv3x3 restore(const kernels::PackSource& source, const std::string& key);

private:
    // One (neighbour offset, output phase) pair per block: output pixel (s*i + py,
    // s*j + px) receives input pixel (i + di, j + dj) through weights rows
    // [b*cout, (b+1)*cout).
    std::vector<kernels::PhaseTerm> blocks_;
    kernels::PackedWeights weights_;  // [blocks * cout, cin], all blocks in one GEMM
    std::vector<float> bias_;         // [blocks * cout]: transposed-conv bias through the taps
    std::vector<float> out_bias_;     // b3, or zeros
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
                                kernels::Precision precision = kernels::Precision::f32);
    int64_t cin() const { return cin_; }
    int64_t cout() const { return cout_; }
    // x [n, h, w, cin] -> y [n, 2h, 2w, cout]; ep is none or relu.
    void forward(const float* x, int64_t n, int64_t h, int64_t w, float* y,
                 kernels::Epilogue ep = kernels::Epilogue::none) const;
    double flops(int64_t n, int64_t h, int64_t w) const;
    // Its parts under `key` (kernels/packed_io.hpp), and the operator back from them.
    void store(kernels::PackSink& sink, const std::string& key) const;
    static UpsampleConv3x3 restore(const kernels::PackSource& source, const std::string& key);

private:
    kernels::PackedWeights weights_;  // [9 * cout, cin]: tap-major rows K_t A
    std::vector<float> tap_bias_;     // [9 * cout]: K_t a (zeros without a 1x1 bias)
    std::vector<float> bias_;         // b3, or zeros
    int64_t cin_ = 0, cout_ = 0;
};

// y = conv1x1(upsample_bilinear2x_align_corners(x)), computed as the upsample of the
// 1x1 conv: bilinear weights sum to one, so the two commute exactly (bias included)
// and the conv runs at a quarter of the pixels. x [n, h, w, cin] -> y [n, 2h, 2w, cout];
// tmp holds n*h*w*cout floats.
void conv1x1_upsample2x(const float* x, int64_t n, int64_t h, int64_t w,
                        const kernels::PackedConv& conv, float* tmp, float* y);

}  // namespace nemo::nets
