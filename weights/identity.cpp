#include "weights/identity.hpp"

#include "core/error.hpp"

namespace nemo::weights {

std::optional<std::string> checkpoint_id(const SafeTensorsFile& file, const std::string& path) {
    auto id = file.metadata(kCheckpointIdKey);
    if (!id) return std::nullopt;
    bool hex = id->size() >= kCheckpointIdMinDigits && id->size() <= kCheckpointIdMaxDigits;
    for (char c : *id) hex = hex && ((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'));
    // A damaged or hand-edited value could be anything: show at most its start, escaped.
    const std::string shown = id->size() > 140 ? id->substr(0, 140) + "..." : *id;
    NEMO_CHECK(hex, path, ": metadata ", kCheckpointIdKey, " \"", printable(shown), "\" (",
               id->size(), " characters) is not ", kCheckpointIdMinDigits, " to ",
               kCheckpointIdMaxDigits, " lowercase hex digits (convert_checkpoint.py writes 32)");
    return id;
}

std::string model_identity(const SafeTensorsFile& file, const std::string& path) {
    if (auto id = checkpoint_id(file, path)) return kCheckpointIdentityPrefix + *id;
    return file.fingerprint();
}

std::string describe_identity(const std::string& identity) {
    const std::string prefix = kCheckpointIdentityPrefix;
    if (identity.empty()) return "none";
    if (identity.compare(0, prefix.size(), prefix) == 0)
        return "checkpoint id " + printable(identity.substr(prefix.size()));
    return "file fingerprint " + printable(identity);
}

}  // namespace nemo::weights
