// libFuzzer target: any bytes given to the safetensors reader either give a file whose
// every tensor loads, or a nemo::Error. Anything else (crash, sanitizer report, another
// exception type) is a bug.
#include <cstddef>
#include <cstdint>

#include "core/error.hpp"
#include "weights/loader.hpp"
#include "weights/safetensors.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    using namespace nemo::weights;
    try {
        const SafeTensorsFile f = SafeTensorsFile::from_bytes({data, data + size}, "fuzz-input");
        (void)f.fingerprint();
        Loader loader(f);
        for (const std::string& name : f.names()) {
            const TensorInfo& info = f.info(name);
            if (info.end < info.begin || info.end > f.data_area().size()) __builtin_trap();
            loader.take(name, info.shape);
        }
        loader.finish();
    } catch (const nemo::Error&) {
    }
    return 0;
}
