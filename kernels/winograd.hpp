#pragma once
// Private to kernels/: the Winograd form of a 3x3 / stride 1 / pad 1 convolution, which
// PackedConv picks for itself (kernels/conv.hpp); the unit test reaches in to try tile 2.
#include <cstdint>
#include <string>
#include <vector>

#include "kernels/gemm.hpp"

namespace nemo::kernels {

class PackSink;
class PackSource;

// Conv2d 3x3, stride 1, zero padding 1 by Winograd F(m x m, 3x3), m = 2 or 4: per
// m x m output tile, (m+2)^2 products of transformed input tiles with transformed
// weights ((m+2)^2 GEMMs over all tiles) replace 9 m^2: 2.25x (m = 2) or 4x (m = 4)
// fewer multiply-adds. Exact in real arithmetic; the float error grows with m (points
// 0, +-1 for m = 2; 0, +-1, +-2 for m = 4), see the unit test and the golden stages.
// y = ep(conv(relu_input ? relu(x) : x) + bias) + residual; residual [n, h, w, cout] or
// null.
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

}  // namespace nemo::kernels
