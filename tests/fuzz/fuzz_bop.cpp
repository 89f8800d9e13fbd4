// libFuzzer target: any bytes read as the JSON of a BOP file give a nemo::Error naming it
// (never nlohmann's bare exception), or, as a targets file, targets with non-negative ids
// and 1..kMaxBopInstances instances, and, as a scene_camera.json, for each image it lists
// (and image 0) intrinsics with positive focal lengths and a numeric depth scale.
#include <cctype>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "cli/bop_io.hpp"
#include "core/error.hpp"

namespace {

// Throws only nemo::Error: anything else escapes to libFuzzer as a crash.
template <class F>
void expect_error_or(F&& f) {
    try {
        f();
    } catch (const nemo::Error& e) {
        if (std::string(e.what()).find("fuzz-input") == std::string::npos) __builtin_trap();
    }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    using namespace nemo::cli;
    const std::string text(reinterpret_cast<const char*>(data), size);
    nlohmann::json j;
    try {
        j = parse_json_text(text, "BOP file", "fuzz-input");
    } catch (const nemo::Error& e) {
        if (std::string(e.what()).find("fuzz-input") == std::string::npos) __builtin_trap();
        return 0;
    }
    expect_error_or([&] {
        for (const BopTarget& t : parse_targets(j, "fuzz-input"))
            if (t.scene < 0 || t.image < 0 || t.obj < 0 || t.count < 1 || t.count > kMaxBopInstances)
                __builtin_trap();
    });
    std::vector<int> images{0};
    if (j.is_object())
        for (const auto& [key, value] : j.items())
            if (!key.empty() && key.size() < 10 && std::isdigit(static_cast<unsigned char>(key[0])) &&
                images.size() < 8)
                images.push_back(std::stoi(key));
    for (int im : images) {
        expect_error_or([&] {
            const nemo_intrinsics K = bop_intrinsics(j, im, "fuzz-input");
            if (!(K.fx > 0 && K.fy > 0)) __builtin_trap();
        });
        expect_error_or([&] { (void)bop_depth_scale(j, im, "fuzz-input"); });
    }
    return 0;
}
