#pragma once
// What the operators (gemm.hpp, conv.hpp, ...) and the per-ISA microkernels
// (microkernels.hpp) share, kept apart so that a microkernel header needs no operator header.
#include <cstdint>

namespace nemo::kernels {

// A row-major float matrix read in place: element (i, j) at data[i * ld + j], so a column
// block of a wider matrix (Q, K and V of one packed projection) is the pointer to its first
// column with the wide matrix's row stride. The sizes come with the operation.
struct ConstMatView {
    const float* data = nullptr;
    int64_t ld = 0;
};
// The same, written.
struct MatView {
    float* data = nullptr;
    int64_t ld = 0;
};

// The activation fused into a product's store (after the bias, before any residual).
enum class Epilogue {
    none,
    relu,
    gelu,        // exact erf GELU, as torch.nn.functional.gelu
    leaky_relu,  // slope 0.01 (torch default)
};

// Width of a packed B panel (PackedWeights and the on-the-fly packing): B element
// (p, j) of the panel lives at b[p * kPanel + j]. Fixed for every ISA so weights packed
// once stay valid when set_isa() switches kernels (narrower ISAs split a panel), and a
// pre-packed file (weights/prepacked.hpp) records it.
inline constexpr int kPanel = 32;

}  // namespace nemo::kernels
