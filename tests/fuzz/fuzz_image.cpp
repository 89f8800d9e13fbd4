// libFuzzer target: image decoding (every stb_image format) gives an RGB image of the
// size it reports, or a nemo::Error.
#include <cstddef>
#include <cstdint>

#include "core/error.hpp"
#include "core/image.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    try {
        const nemo::RgbImage img = nemo::decode_image({data, size}, "fuzz-input");
        if (img.pixels.size() != size_t(img.width) * size_t(img.height) * 3) __builtin_trap();
        (void)nemo::image_to_tensor(img);
    } catch (const nemo::Error&) {
    }
    return 0;
}
