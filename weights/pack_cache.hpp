#pragma once
// The packing cache: a plain weights file is packed once, on its first load, into a
// pre-packed copy (weights/prepacked.hpp) in a cache directory, and later loads map that
// copy instead of packing again (Model::load, docs/weights.md "Packing cache"). A copy is
// found by a digest of what decides its contents: the source's model identity, its header
// (tensor names, dtypes, shapes, metadata: the F32 and BF16 files of one checkpoint share
// their identity but not their panels), the precision and the panel width. The packing
// format version is checked inside the copy: a copy of another version is packed again in
// place, so upgrades do not pile up stale copies.
#include <string>

#include "kernels/gemm.hpp"
#include "weights/safetensors.hpp"

namespace nemo::weights {

inline constexpr const char* kCacheDirEnv = "NEMO_CACHE_DIR";

// The cache directory: `dir` when not empty, else $NEMO_CACHE_DIR when set and not empty,
// else $XDG_CACHE_HOME/nemo-cpp, else $HOME/.cache/nemo-cpp. Empty (no cache) when that
// is "off", or when neither XDG_CACHE_HOME nor HOME is set.
std::string cache_directory(const std::string& dir);

// The path in `dir` of the packed copy of `source` (whose model identity is `identity`)
// in `precision`.
std::string cache_file(const std::string& dir, const SafeTensorsFile& source,
                       const std::string& identity, kernels::Precision precision);

}  // namespace nemo::weights
