// libFuzzer target: the option values users type. Each of the first lines of the input is
// given as --intrinsics, --box and --anchor-pose (a value or a nemo::Error) and, when it is
// a pattern without '/', as a frame glob inside a temporary folder made here (so no pattern
// can reach another folder): the values hold what their checks promise, the matches are
// sorted names of that folder.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

#include "cli/option_values.hpp"
#include "core/error.hpp"

namespace {

namespace fs = std::filesystem;

// a.png, b.jpg, c.txt and the folder d/ with e.png, made once per process, removed at exit.
struct FrameFolder {
    std::string path;
    FrameFolder() {
        path = (fs::temp_directory_path() / "nemo-fuzz-glob-XXXXXX").string();
        if (!::mkdtemp(path.data())) __builtin_trap();
        for (const char* f : {"a.png", "b.jpg", "c.txt"}) std::ofstream(fs::path(path) / f) << "x";
        fs::create_directory(fs::path(path) / "d");
        std::ofstream(fs::path(path) / "d" / "e.png") << "x";
    }
    ~FrameFolder() { fs::remove_all(path); }
};

const std::string& frame_folder() {
    static const FrameFolder folder;
    return folder.path;
}

template <class F>
void value_or_error(F&& f) {
    try {
        f();
    } catch (const nemo::Error&) {
    }
}

bool finite(const auto& values) {
    return std::all_of(std::begin(values), std::end(values), [](double v) { return std::isfinite(v); });
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    using namespace nemo::cli;
    const std::string text(reinterpret_cast<const char*>(data), size);
    size_t start = 0;
    for (int line = 0; line < 4 && start <= text.size(); ++line) {
        const size_t end = std::min(text.find('\n', start), text.size());
        const std::string value = text.substr(start, end - start);
        start = end + 1;
        value_or_error([&] {
            const auto K = intrinsics_value(value, "fuzz");
            if (!(K.fx > 0 && K.fy > 0) || !finite(std::array{K.fx, K.fy, K.cx, K.cy})) __builtin_trap();
        });
        value_or_error([&] {
            const auto b = box_value(value, "fuzz", "box");
            const double width = b.x1 - b.x0, height = b.y1 - b.y0;
            if (!(width > 0 && height > 0) || !finite(std::array{b.x0, b.y0, b.x1, b.y1}) ||
                std::abs(width - height) > 1e-6 * width)
                __builtin_trap();
        });
        value_or_error([&] {
            const auto p = anchor_pose_value(value, "fuzz");
            if (!finite(p.R) || !finite(p.t)) __builtin_trap();
        });
        // As nemo track does: only a pattern is globbed.
        if (!is_glob_pattern(value) || value.find('/') != std::string::npos || value.find('\0') != std::string::npos)
            continue;
        value_or_error([&] {
            const std::string prefix = frame_folder() + "/";
            const auto files = glob_files(prefix + value);
            if (!std::is_sorted(files.begin(), files.end())) __builtin_trap();
            for (const std::string& f : files)
                if (f.rfind(prefix, 0) != 0 || f.find('/', prefix.size()) != std::string::npos) __builtin_trap();
        });
    }
    return 0;
}
