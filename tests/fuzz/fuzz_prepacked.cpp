// libFuzzer target: any bytes read as a pre-packed weights file (`nemo pack`): the record
// (metadata JSON: version, panel, precision, ints, folded, weights [n, k, precision]) and
// every part it hands out. A damaged record or part is a nemo::Error; packed weights handed
// out are a view of exactly storage_bytes(n, k) inside the file (the last byte is read, so
// ASan flags any view past the mapping).
#include <cmath>
#include <cstddef>
#include <cstdint>

#include "core/error.hpp"
#include "weights/prepacked.hpp"
#include "weights/safetensors.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    using namespace nemo;
    try {
        const auto file = weights::SafeTensorsFile::from_bytes({data, data + size}, "fuzz-input");
        if (!weights::is_prepacked(file)) return 0;
        weights::PrepackedSource src(file);
        try {
            src.check_mapped_panels();  // the loader's one pass over the aligned panels
        } catch (const Error&) {
        }
        for (const std::string& name : file.names()) {
            try {
                const kernels::PackedWeights w = src.weights(name);
                const size_t bytes = kernels::PackedWeights::storage_bytes(w.n(), w.k(), w.bf16_storage());
                if (w.n() < 1 || w.k() < 1 || bytes == 0 || bytes != w.bytes() || bytes > size) __builtin_trap();
                const auto* last = w.bf16_storage() ? reinterpret_cast<const uint8_t*>(w.data16())
                                                    : reinterpret_cast<const uint8_t*>(w.data());
                volatile uint8_t sink = last[bytes - 1];
                (void)sink;
            } catch (const Error&) {
            }
            try {
                for (float v : src.floats(name, -1))
                    if (!std::isfinite(v)) __builtin_trap();
            } catch (const Error&) {
            }
        }
    } catch (const Error&) {
    }
    return 0;
}
