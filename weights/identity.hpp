#pragma once
// A model file's identity: what a NeMO records (metadata "model_fingerprint") as the weights
// it was encoded with, and what decode, transform and concat compare.
//
// - A file written by weights/convert_checkpoint.py carries metadata "checkpoint_id": a
//   digest of the checkpoint's config and float32 tensor values taken before the cast to
//   the file's dtype, so the F32, F16 and BF16 files of one checkpoint share it. Its
//   identity is "checkpoint:<id>", and nothing of the data area is read for it.
// - A file without one (older conversions, files written by other tools) is identified by
//   SafeTensorsFile::fingerprint(), 16 hex digits, as before: NeMOs encoded with such a
//   file keep decoding with it.
#include <optional>
#include <string>

#include "weights/safetensors.hpp"

namespace nemo::weights {

inline constexpr const char* kCheckpointIdKey = "checkpoint_id";
inline constexpr const char* kCheckpointIdentityPrefix = "checkpoint:";
inline constexpr size_t kCheckpointIdMinDigits = 16, kCheckpointIdMaxDigits = 128;

// The file's metadata checkpoint_id, or nothing when it has none. Throws nemo::Error naming
// `path` unless it is 16 to 128 lowercase hex digits.
std::optional<std::string> checkpoint_id(const SafeTensorsFile& file, const std::string& path);

// "checkpoint:<id>" when the file has a checkpoint_id, else file.fingerprint() (one pass
// over the whole file).
std::string model_identity(const SafeTensorsFile& file, const std::string& path);

// An identity for messages: "checkpoint id <hex>", "file fingerprint <hex>" or "none".
std::string describe_identity(const std::string& identity);

}  // namespace nemo::weights
