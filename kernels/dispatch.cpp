// ISA selection: the table of the CPU's best ISA (or NEMO_ISA's), filled once. The generic
// table is kernels/generic/gemm_generic.cpp, the others kernels/x86/ and kernels/arm/.
#include "kernels/dispatch.hpp"

#include <atomic>
#include <cstdlib>
#include <cstring>
#include <string>

#if NEMO_ARM
#include <sys/auxv.h>  // getauxval, HWCAP_ASIMDDP
#endif

#include "core/error.hpp"
#include "kernels/microkernels.hpp"

namespace nemo::kernels {
namespace detail {
namespace {

std::atomic<const IsaKernels*> g_active{nullptr};

bool cpu_supports(Isa isa) {
    switch (isa) {
        case Isa::generic: return true;
#if NEMO_X86
        case Isa::avx2:
            return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
        case Isa::avx512:
            return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                   __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512vl") &&
                   __builtin_cpu_supports("fma");
        case Isa::avx2_vnni:
            return cpu_supports(Isa::avx2) && __builtin_cpu_supports("avxvnni");
        case Isa::avx512_vnni:
            return cpu_supports(Isa::avx512) && __builtin_cpu_supports("avx512vnni");
        case Isa::avx512_bf16:  // every CPU with AVX512_BF16 has AVX512-VNNI
            return cpu_supports(Isa::avx512_vnni) && __builtin_cpu_supports("avx512bf16");
#endif
#if NEMO_ARM
        case Isa::neon: return true;  // AArch64 always has Advanced SIMD
        // Armv8.2's dot product (Cortex-A55/A76 and later; not the A53/A72 class).
        case Isa::neon_dotprod: return (getauxval(AT_HWCAP) & HWCAP_ASIMDDP) != 0;
#endif
        default: return false;
    }
}

const IsaKernels& table_for(Isa isa) {
    switch (isa) {
#if NEMO_X86
        case Isa::avx2: return avx2_kernels();
        case Isa::avx2_vnni: return avx2_vnni_kernels();
        case Isa::avx512: return avx512_kernels();
        case Isa::avx512_vnni: return avx512_vnni_kernels();
        case Isa::avx512_bf16: return avx512_bf16_kernels();
#endif
#if NEMO_ARM
        case Isa::neon: return neon_kernels();
        case Isa::neon_dotprod: return neon_dotprod_kernels();
#endif
        default: return generic_kernels();
    }
}

// The best available ISA, or the one NEMO_ISA names.
const IsaKernels& choose() {
    const std::vector<Isa> isas = available_isas();
    if (const char* env = std::getenv("NEMO_ISA"); env && *env) {
        for (Isa isa : isas)
            if (std::strcmp(env, isa_name(isa)) == 0) return table_for(isa);
        std::string names;
        for (Isa isa : isas) names += std::string(names.empty() ? "" : ", ") + isa_name(isa);
        fail("NEMO_ISA=", env, " is not available on this build/CPU (available: ", names, ")");
    }
    return table_for(isas.back());
}

}  // namespace

const IsaKernels& active_kernels() {
    const IsaKernels* k = g_active.load(std::memory_order_acquire);
    if (!k) {
        k = &choose();
        g_active.store(k, std::memory_order_release);
    }
    return *k;
}

}  // namespace detail

const char* isa_name(Isa isa) {
    switch (isa) {
        case Isa::generic: return "generic";
        case Isa::avx2: return "avx2";
        case Isa::avx2_vnni: return "avxvnni";
        case Isa::avx512: return "avx512";
        case Isa::avx512_vnni: return "avx512vnni";
        case Isa::avx512_bf16: return "avx512bf16";
        case Isa::neon: return "neon";
        case Isa::neon_dotprod: return "neondot";
    }
    return "unknown";
}

// Ordered from least to most capable.
std::vector<Isa> available_isas() {
    std::vector<Isa> out;
    for (Isa isa : {Isa::generic, Isa::avx2, Isa::avx2_vnni, Isa::avx512, Isa::avx512_vnni,
                    Isa::avx512_bf16, Isa::neon, Isa::neon_dotprod})
        if (detail::cpu_supports(isa)) out.push_back(isa);
    return out;
}

Isa active_isa() { return detail::active_kernels().isa; }

void set_isa(Isa isa) {
    NEMO_CHECK(detail::cpu_supports(isa), "set_isa: ISA ", isa_name(isa),
               " is not available on this build/CPU");
    detail::g_active.store(&detail::table_for(isa), std::memory_order_release);
}

}  // namespace nemo::kernels
