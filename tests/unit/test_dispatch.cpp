// ISA selection: the generic table is always there, set_isa switches and rejects.
#include <catch2/catch.hpp>

#include <algorithm>
#include <string>

#include "core/error.hpp"
#include "kernels/dispatch.hpp"
#include "kernels/microkernels.hpp"

using namespace nemo::kernels;

TEST_CASE("generic is always available and listed first", "[dispatch]") {
    const auto isas = available_isas();
    REQUIRE(!isas.empty());
    CHECK(isas.front() == Isa::generic);
}

TEST_CASE("set_isa switches the kernel table", "[dispatch]") {
    const Isa before = active_isa();
    for (Isa isa : available_isas()) {
        set_isa(isa);
        CHECK(active_isa() == isa);
        CHECK(detail::active_kernels().isa == isa);
        CHECK(detail::active_kernels().mr >= 1);
        CHECK(detail::active_kernels().mr_i8 >= 1);
        CHECK(detail::active_kernels().tile_i8 != nullptr);
        CHECK(detail::active_kernels().quantize_i8 != nullptr);
        CHECK(std::string(isa_name(isa)) != "unknown");
    }
    set_isa(before);
}

TEST_CASE("available_isas lists least to most capable, NEMO_ISA's names", "[dispatch]") {
    const auto isas = available_isas();
    CHECK(std::is_sorted(isas.begin(), isas.end()));  // the enum's order is the capability order
    const char* names[] = {"generic", "avx2", "avxvnni", "avx512", "avx512vnni", "avx512bf16",
                           "neon", "neondot"};
    for (int i = 0; i <= int(Isa::neon_dotprod); ++i) CHECK(std::string(isa_name(Isa(i))) == names[i]);
}

TEST_CASE("set_isa rejects an ISA this build/CPU lacks", "[dispatch]") {
    const auto isas = available_isas();
    for (Isa isa : {Isa::avx2, Isa::avx2_vnni, Isa::avx512, Isa::avx512_vnni, Isa::avx512_bf16,
                    Isa::neon, Isa::neon_dotprod})
        if (std::find(isas.begin(), isas.end(), isa) == isas.end())
            CHECK_THROWS_AS(set_isa(isa), nemo::Error);
}

TEST_CASE("x86 builds detect AVX2/AVX-512 from the CPU", "[dispatch]") {
#if defined(__x86_64__)
    const auto isas = available_isas();
    const bool has = std::find(isas.begin(), isas.end(), Isa::avx512) != isas.end();
    CHECK(has == (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512bw") &&
                  __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512vl")));
    const bool has2 = std::find(isas.begin(), isas.end(), Isa::avx2) != isas.end();
    CHECK(has2 == (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")));
    const auto listed = [&](Isa isa) { return std::find(isas.begin(), isas.end(), isa) != isas.end(); };
    CHECK(listed(Isa::avx2_vnni) == (has2 && __builtin_cpu_supports("avxvnni")));
    CHECK(listed(Isa::avx512_vnni) == (has && __builtin_cpu_supports("avx512vnni")));
    CHECK(listed(Isa::avx512_bf16) ==
          (listed(Isa::avx512_vnni) && __builtin_cpu_supports("avx512bf16")));
#else
    SUCCEED("not an x86 build");
#endif
}

// Without NEMO_ARM (CMAKE_SYSTEM_PROCESSOR not matched) the kernel tests would test the
// generic table only. (Whether neondot must be there: test_gemm_i8.cpp.)
TEST_CASE("aarch64 builds have the NEON kernels", "[dispatch]") {
#if defined(__aarch64__)
    const auto isas = available_isas();
    CHECK(std::find(isas.begin(), isas.end(), Isa::neon) != isas.end());
    const bool dot = std::find(isas.begin(), isas.end(), Isa::neon_dotprod) != isas.end();
    CHECK(isas.back() == (dot ? Isa::neon_dotprod : Isa::neon));
#else
    SUCCEED("not an aarch64 build");
#endif
}
