// libFuzzer target: any bytes given to the 16-bit depth PNG reader give an [H, W] map of
// finite non-negative depths (raw * scale), or a nemo::Error.
#include <cmath>
#include <cstddef>
#include <cstdint>

#include "core/error.hpp"
#include "core/image.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    try {
        const nemo::Tensor d = nemo::decode_depth_png({data, size}, "fuzz-input", 0.001);
        if (d.dim() != 2 || d.size(0) < 1 || d.size(1) < 1) __builtin_trap();
        for (float v : d.values())
            if (!(std::isfinite(v) && v >= 0 && v <= 65.535f + 1e-3f)) __builtin_trap();
    } catch (const nemo::Error&) {
    }
    return 0;
}
