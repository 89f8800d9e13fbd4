// AVX512-VNNI kernels: the AVX-512 table with int8 products by vpdpbusd (per int32 lane,
// the dot product of 4 unsigned by 4 signed bytes added to the lane, without saturation).
// A 14 x 32 tile as the f32 one: 28 zmm accumulators, each B register 16 columns x one k
// group of 4 of an int8 panel, A broadcast one group (4 bytes) at a time. vpdpbusd's
// first operand is unsigned, so A is read as q + 128 (I8Rows::u8) and the store subtracts
// 128 * the column's sum of B: sum (q + 128) b = sum q b + 128 sum b, exact in int32.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // as gemm_avx512.cpp
#include "kernels/x86/avx512_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
const IsaKernels& avx512_vnni_kernels() {
    static const IsaKernels k = with_i8_tile<Avx512, Vnni512, kAvx512Mr, 2>(
        avx512_kernels(), Isa::avx512_vnni, I8Rows::u8);
    return k;
}

}  // namespace nemo::kernels::detail
