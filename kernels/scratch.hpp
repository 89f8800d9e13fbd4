#pragma once
// The one pool of grow-only per-thread scratch buffers (uninitialised), so hot calls pay
// for neither allocation nor page faults. A slot's pointer stays valid until the same
// thread asks that slot for more or releases its pool; each caller uses its own slots.
#include <cstddef>

namespace nemo::kernels {

enum class Scratch {
    gemm_b,        // gemm(): B packed per call
    gemm_input,    // linear(): its input quantized or rounded (QuantizedRows::in_scratch)
    gemm_rows,     // linear() into QuantizedRows: one thread's block of float rows
    norm_row,      // layernorm() into QuantizedRows: one normalised row
    attn_tile,     // attention: a block's scores and accumulators
    attn_kv,       // attention: K and V rounded to bf16
    conv_patches,  // conv2d: im2col patches (per worker thread)
    conv_product,  // conv_transpose: a tile of the product
    winograd,      // conv2d by Winograd: transformed tiles
    fused,         // the model layer's fused operators (nets/)
    count
};

float* scratch(Scratch slot, size_t n);

// Frees every slot of the calling thread and of the OpenMP threads it runs parallel
// regions on, and the freed blocks allocate_floats keeps (release_cached_blocks). For
// after one-off large products (such as a load's packs), which would otherwise hold that
// memory for the threads' lives.
void release_scratch();

}  // namespace nemo::kernels
