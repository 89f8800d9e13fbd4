#pragma once
// Which SIMD microkernels run. Chosen once from the CPU (or the NEMO_ISA environment
// variable: generic|avx2|avx512|avx512bf16|neon); tests switch it to run every path on one machine.
#include <vector>

namespace nemo::kernels {

// avx512_bf16: the AVX-512 kernels plus bf16 dot products (Precision::bf16 arithmetic).
enum class Isa { generic, avx2, avx512, avx512_bf16, neon };

const char* isa_name(Isa isa);
// The ISAs this build has kernels for and this CPU can run (always includes generic).
std::vector<Isa> available_isas();
// The ISA in use now.
Isa active_isa();
// Switches all kernels to `isa`; throws nemo::Error if it is not available.
void set_isa(Isa isa);

}  // namespace nemo::kernels
