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
        CHECK(std::string(isa_name(isa)) != "unknown");
    }
    set_isa(before);
}

TEST_CASE("set_isa rejects an ISA this build/CPU lacks", "[dispatch]") {
    const auto isas = available_isas();
    for (Isa isa : {Isa::avx2, Isa::avx512, Isa::neon})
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
#else
    SUCCEED("not an x86 build");
#endif
}

// Without NEMO_ARM (CMAKE_SYSTEM_PROCESSOR not matched) the kernel tests would test the
// generic table only.
TEST_CASE("aarch64 builds have the NEON kernels", "[dispatch]") {
#if defined(__aarch64__)
    CHECK(available_isas().back() == Isa::neon);
#else
    SUCCEED("not an aarch64 build");
#endif
}
