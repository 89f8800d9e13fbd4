// AVX-VNNI kernels: the AVX2 table with int8 products by the VEX form of vpdpbusd (ymm),
// in the scheme of gemm_avx512vnni.cpp (A as q + 128, the store subtracting 128 * B's
// column sums). A 6 x 16 tile: 12 ymm accumulators, 2 for B, 1 broadcast A (of 16),
// run over the two halves of each panel.
#include "kernels/x86/avx2_ops.hpp"
#include "kernels/x86/simd_kernels.hpp"

namespace nemo::kernels::detail {
namespace {

constexpr int kMrI8 = 6;

struct Vnni256 {
    using acc = __m256i;
    static constexpr int C = 8, P = 1, bytes = 1;
    static acc zero() { return _mm256_setzero_si256(); }
    static acc load_b(const int8_t* p) {
        return _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p));
    }
    static acc bcast_a(const uint8_t* p) {
        int32_t v;
        __builtin_memcpy(&v, p, 4);
        return _mm256_set1_epi32(v);
    }
    static acc dot(acc c, acc a, acc b) { return _mm256_dpbusd_avx_epi32(c, a, b); }
    static __m256 sums(const acc* a, const int32_t* colsum, int col, int n) {
        const __m256i cs = _mm256_maskload_epi32(colsum + col, Avx2::mask(n));
        return _mm256_cvtepi32_ps(_mm256_sub_epi32(a[0], _mm256_slli_epi32(cs, 7)));
    }
};

}  // namespace

const IsaKernels& avx2_vnni_kernels() {
    static const IsaKernels k = [] {
        IsaKernels t = avx2_kernels();
        t.isa = Isa::avx2_vnni;
        t.mr_i8 = kMrI8;
        t.i8_rows = I8Rows::u8;
        t.tile_i8 = tile_i8<Avx2, Vnni256, kMrI8, 2>;
        return t;
    }();
    return k;
}

}  // namespace nemo::kernels::detail
