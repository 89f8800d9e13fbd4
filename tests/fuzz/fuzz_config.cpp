// libFuzzer target: the config JSON parser accepts a config or throws nemo::Error.
#include <cstddef>
#include <cstdint>
#include <string>

#include "core/error.hpp"
#include "weights/config.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    try {
        nemo::weights::ModelConfig::from_json(
            std::string(reinterpret_cast<const char*>(data), size), "fuzz-input");
    } catch (const nemo::Error&) {
    }
    return 0;
}
