// libFuzzer target: any bytes given to the NeMO object reader (the safetensors reader plus
// the object's metadata, shape and finiteness checks) either give an object that validates
// with consistent shapes, or a nemo::Error. Anything else is a bug.
#include <cmath>
#include <cstddef>
#include <cstdint>

#include "core/error.hpp"
#include "nets/nemo_object.hpp"
#include "weights/safetensors.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    using namespace nemo;
    try {
        const auto file = weights::SafeTensorsFile::from_bytes({data, data + size}, "fuzz-input");
        const nets::NemoObject o = nets::NemoObject::read(file, "fuzz-input");
        const int64_t n = o.num_points(), d = o.dim();
        if (n < 1 || d < 1 || o.features_3d_updated.size(0) != n ||
            o.features_3d_updated.size(1) != d || o.gradients.size(1) != 3)
            __builtin_trap();
        for (float v : o.features_3d_updated.values())
            if (!std::isfinite(v)) __builtin_trap();
    } catch (const Error&) {
    }
    return 0;
}
