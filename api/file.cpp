// The C API's file inspection (api/nemo/nemo.h, "files"): a safetensors file's header, and
// what a weights file says of its model without building it (`nemo-cpp info`).
#include <cstdio>
#include <map>
#include <memory>
#include <optional>

#include "api/internal.hpp"
#include "weights/config.hpp"
#include "weights/identity.hpp"
#include "weights/prepacked.hpp"
#include "weights/safetensors.hpp"

struct nemo_file {
    uint32_t tag = kFileTag;
    nemo::weights::SafeTensorsFile file;
    std::vector<std::string> names;
    // nemo_file_model_value's answers by key, made on its first call.
    std::map<std::string, std::string> model_values;
};

using namespace nemo;
using namespace nemo::api_impl;

namespace {

const nemo_file& file_of(const nemo_file* f) { return handle(f, kFileTag, "file"); }

// What a weights file says of its model (nemo_file_model_value's keys), from the header.
std::map<std::string, std::string> model_values(const weights::SafeTensorsFile& st,
                                                const std::vector<std::string>& names) {
    const std::string& path = st.path();
    const std::string format = st.metadata("format").value_or("(none)");
    NEMO_CHECK(format == "nemo-model", path, ": not a weights file (format is '", printable(format), "')");
    const std::optional<weights::PrepackedSource> packed =
        weights::is_prepacked(st) ? std::optional<weights::PrepackedSource>(st) : std::nullopt;
    // A malformed checkpoint_id is refused, as decoding would.
    const auto id = weights::checkpoint_id(st, path);
    const auto config = st.metadata("config");
    NEMO_CHECK(config.has_value(), path, ": metadata has no \"config\"");
    // The checkpoint's tensors: a pre-packed file's kept ones and those it folded into
    // packed operators (its packed parts, named with '@', are not parameters).
    std::map<std::string, std::vector<int64_t>> shapes;
    for (const auto& n : names)
        if (!packed || n.find('@') == std::string::npos) shapes[n] = st.info(n).shape;
    if (packed) shapes.insert(packed->folded().begin(), packed->folded().end());
    double params = 0;
    for (const auto& [n, shape] : shapes) {
        double k = 1;
        for (int64_t d : shape) k *= double(d);
        params += k;
    }
    // Widths from shapes, as Model::load reads them.
    const auto dim = [&](const char* name, size_t axis) -> int64_t {
        const auto it = shapes.find(name);
        if (it == shapes.end()) return 0;
        return axis < it->second.size() ? it->second[axis] : 0;
    };
    char parameters[32];
    std::snprintf(parameters, sizeof parameters, "%.0f", params);
    return {
        {"identity", packed ? weights::describe_identity(packed->identity())
                     : id   ? weights::kCheckpointIdentityPrefix + *id
                            : "the file fingerprint (no checkpoint_id in the metadata)"},
        {"parameters", parameters},
        {"prepacked", packed ? "1" : "0"},
        {"packed_precision", kernels::precision_name(packed ? packed->precision() : kernels::Precision::f32)},
        {"packed_version", std::to_string(weights::kPackedVersion)},
        {"width", std::to_string(dim("point_encoder.skip_mlp.output_layer.weight", 0))},
        {"patch", std::to_string(dim("backbone.patch_embed.proj.weight", 2))},
        {"config", weights::ModelConfig::from_json(*config, path).to_json()}};
}

}  // namespace

extern "C" {

nemo_status nemo_file_open(const char* path, nemo_file** file) {
    return guard("nemo_file_open", [&] {
        need(path, "path");
        need(file, "file");
        auto f = std::make_unique<nemo_file>(nemo_file{kFileTag, weights::SafeTensorsFile::open(path), {}, {}});
        f->names = f->file.names();
        *file = f.release();
    });
}

void nemo_file_free(nemo_file* f) { free_handle(f, kFileTag); }

const char* nemo_file_metadata(const nemo_file* f, const char* key) {
    if (!f || f->tag != kFileTag || !key) return nullptr;
    const auto& m = f->file.metadata();
    const auto it = m.find(key);
    return it == m.end() ? nullptr : it->second.c_str();
}

size_t nemo_file_tensor_count(const nemo_file* f) {
    return f && f->tag == kFileTag ? f->names.size() : 0;
}

void nemo_tensor_info_init(nemo_tensor_info* i) { init_struct(i); }

nemo_status nemo_file_tensor(const nemo_file* f, size_t i, nemo_tensor_info* info) {
    return guard("nemo_file_tensor", [&] {
        const nemo_file& file = file_of(f);
        if (i >= file.names.size()) bad_argument("tensor ", i, " out of range: ", file.names.size(), " tensors");
        const weights::TensorInfo& t = file.file.info(file.names[i]);
        NEMO_CHECK(t.shape.size() <= NEMO_MAX_RANK, file.file.path(), ": tensor ", printable(file.names[i]),
                   " has rank ", t.shape.size(), ", more than this API's ", NEMO_MAX_RANK);
        nemo_tensor_info o;
        nemo_tensor_info_init(&o);
        o.name = file.names[i].c_str();
        o.dtype = weights::dtype_name(t.dtype);
        o.rank = int(t.shape.size());
        std::copy(t.shape.begin(), t.shape.end(), o.shape);
        write_struct(o, info, "info");
    });
}

nemo_status nemo_file_model_value(const nemo_file* f, const char* key, const char** value) {
    return guard("nemo_file_model_value", [&] {
        file_of(f);
        need(key, "key");
        need(value, "value");
        // The handle keeps the strings the result points to.
        nemo_file& file = const_cast<nemo_file&>(*f);
        if (file.model_values.empty()) file.model_values = model_values(file.file, file.names);
        const auto it = file.model_values.find(key);
        if (it == file.model_values.end()) {
            std::string keys;
            for (const auto& [k, v] : file.model_values) keys += (keys.empty() ? "" : ", ") + k;
            bad_argument("key '", printable(key), "' is not one of ", keys);
        }
        *value = it->second.c_str();
    });
}

}  // extern "C"
