#include "weights/pack_cache.hpp"

#include <cstdio>
#include <cstdlib>
#include <filesystem>

namespace nemo::weights {

namespace {

std::string env(const char* name) {
    const char* v = std::getenv(name);
    return v ? v : "";
}

}  // namespace

std::string cache_directory(const std::string& dir) {
    std::string d = dir.empty() ? env(kCacheDirEnv) : dir;
    if (d.empty()) {
        if (const std::string xdg = env("XDG_CACHE_HOME"); !xdg.empty()) d = xdg + "/nemo-cpp";
        else if (const std::string home = env("HOME"); !home.empty()) d = home + "/.cache/nemo-cpp";
    }
    return d == "off" ? "" : d;
}

std::string cache_file(const std::string& dir, const SafeTensorsFile& source,
                       const std::string& identity, kernels::Precision precision) {
    const auto header = source.header_bytes();
    std::string key = "nemo-pack-cache-1";
    // Under int8 the float products' panels depend on the CPU (kernels::float_precision).
    std::string packing = kernels::precision_name(precision);
    if (precision == kernels::Precision::int8)
        packing += std::string("+") + kernels::precision_name(kernels::float_precision(precision));
    for (const std::string& part :
         {identity, std::string(header.begin(), header.end()), packing,
          std::to_string(kernels::kPanel)})
        key += '\0' + part;
    const std::string digest =
        digest_hex({reinterpret_cast<const uint8_t*>(key.data()), key.size()});
    return (std::filesystem::path(dir) / (digest + "." + kernels::precision_name(precision) +
                                          ".safetensors"))
        .string();
}

}  // namespace nemo::weights
