#pragma once
// Which SIMD microkernels run. Chosen once from the CPU (or the NEMO_ISA environment
// variable: generic|avx2|avxvnni|avx512|avx512vnni|avx512bf16|neon|neondot); tests switch it to run every path on one machine.
#include <vector>

namespace nemo::kernels {

// avx2_vnni: AVX2 plus AVX-VNNI's 8-bit dot products (ymm vpdpbusd) for Precision::int8;
// avx512_vnni: AVX-512 plus AVX512-VNNI (zmm vpdpbusd); avx512_bf16: that plus bf16 dot
// products (Precision::bf16 arithmetic); neon_dotprod: NEON plus Armv8.2's SDOT.
enum class Isa { generic, avx2, avx2_vnni, avx512, avx512_vnni, avx512_bf16, neon, neon_dotprod };

const char* isa_name(Isa isa);
// The ISAs this build has kernels for and this CPU can run (always includes generic).
std::vector<Isa> available_isas();
// The ISA in use now.
Isa active_isa();
// Switches all kernels to `isa`; throws nemo::Error if it is not available.
void set_isa(Isa isa);

}  // namespace nemo::kernels
