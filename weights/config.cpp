#include "weights/config.hpp"

#include <climits>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>

#include "core/error.hpp"

namespace nemo::weights {

namespace {

using json = nlohmann::json;

// Looks fields up by dotted path ("model.encoder_layers") and names path and source in
// every error.
class Fields {
public:
    Fields(const json& root, const std::string& source) : root_(root), source_(source) {}

    const json& at(const std::string& path) const {
        const json* node = &root_;
        size_t start = 0;
        while (true) {
            const size_t dot = path.find('.', start);
            const std::string key = path.substr(start, dot - start);
            const std::string so_far = path.substr(0, dot);
            NEMO_CHECK(node->is_object(), "config of ", source_, ": ",
                       path.substr(0, start ? start - 1 : 0), " is ", node->type_name(),
                       ", not an object (needed for field ", path, ")");
            auto it = node->find(key);
            NEMO_CHECK(it != node->end(), "config of ", source_, ": missing field ", so_far);
            node = &*it;
            if (dot == std::string::npos) return *node;
            start = dot + 1;
        }
    }

    [[noreturn]] void wrong(const std::string& path, const json& v, const char* want) const {
        fail("config of ", source_, ": field ", path, " is ", v.type_name(), " ", v.dump(),
             ", expected ", want);
    }

    int integer(const std::string& path, int min_value) const {
        const json& v = at(path);
        if (!v.is_number_integer()) wrong(path, v, "an integer");
        const bool neg = v.is_number_unsigned() ? false : v.get<int64_t>() < 0;
        if (!neg && v.get<uint64_t>() > uint64_t(INT_MAX)) wrong(path, v, "a smaller integer");
        const int64_t x = neg ? v.get<int64_t>() : int64_t(v.get<uint64_t>());
        NEMO_CHECK(x >= min_value, "config of ", source_, ": field ", path, " is ", x,
                   ", must be at least ", min_value);
        return int(x);
    }

    bool boolean(const std::string& path) const {
        const json& v = at(path);
        if (!v.is_boolean()) wrong(path, v, "true or false");
        return v.get<bool>();
    }

    std::string string(const std::string& path, std::initializer_list<const char*> allowed) const {
        const json& v = at(path);
        if (!v.is_string()) wrong(path, v, "a string");
        const std::string s = v.get<std::string>();
        if (allowed.size() == 0) {
            NEMO_CHECK(!s.empty(), "config of ", source_, ": field ", path, " is empty");
            return s;
        }
        std::string list;
        for (const char* a : allowed) {
            if (s == a) return s;
            list += list.empty() ? a : std::string(", ") + a;
        }
        fail("config of ", source_, ": field ", path, " is \"", s, "\", expected one of ", list);
    }

    // [name, vmin, vmax]; bounds are numbers or "inf" / "-inf" / "nan".
    OutputMode mode(const std::string& path) const {
        const json& v = at(path);
        if (!v.is_array() || v.size() != 3 || !v[0].is_string())
            wrong(path, v, "a list [name, vmin, vmax]");
        OutputMode m;
        m.name = v[0].get<std::string>();
        NEMO_CHECK(!m.name.empty(), "config of ", source_, ": field ", path, " has an empty name");
        m.vmin = bound(path, v, 1);
        m.vmax = bound(path, v, 2);
        return m;
    }

private:
    double bound(const std::string& path, const json& list, size_t i) const {
        const json& b = list[i];
        if (b.is_number()) return b.get<double>();
        if (b.is_string()) {
            const std::string s = b.get<std::string>();
            if (s == "inf") return std::numeric_limits<double>::infinity();
            if (s == "-inf") return -std::numeric_limits<double>::infinity();
            if (s == "nan") return std::numeric_limits<double>::quiet_NaN();
        }
        fail("config of ", source_, ": field ", path, "[", i, "] is ", b.type_name(), " ",
             b.dump(), ", expected a number or \"inf\", \"-inf\", \"nan\"");
    }

    const json& root_;
    const std::string& source_;
};

}  // namespace

ModelConfig ModelConfig::from_json(const std::string& text, const std::string& source) {
    json root;
    try {
        root = json::parse(text);
    } catch (const json::exception& e) {
        fail("config of ", source, ": not valid JSON (", printable(e.what()), ")");
    }
    NEMO_CHECK(root.is_object(), "config of ", source, ": is JSON ", root.type_name(),
               ", not an object");
    const Fields f(root, source);
    ModelConfig c;
    c.img_size = f.integer("dataset.img_size", 1);
    c.backbone_name = f.string("model.backbone_name", {"dinov2"});
    c.backbone_type = f.string("model.backbone_type", {"vits14", "vitb14", "vitl14", "vitg14"});
    c.backbone_out_dim = f.integer("model.backbone_out_dim", 1);
    c.pos_enc_length = f.integer("model.pos_enc_length", 0);
    c.encoder_layers = f.integer("model.encoder_layers", 0);
    c.lifting_decoder_layers = f.integer("model.lifting_decoder_layers", 0);
    c.lifting_cross_attention_layers = f.integer("model.lifting_cross_attention_layers", 0);
    c.lifting_self_attention_layers = f.integer("model.lifting_self_attention_layers", 0);
    c.norm_first = f.boolean("model.norm_first");
    c.use_flash_attn = f.boolean("model.use_flash_attn");
    c.decoder_layers = f.integer("model.decoder_layers", 0);
    c.cross_attention_layers = f.integer("model.cross_attention_layers", 0);
    c.self_attention_layers = f.integer("model.self_attention_layers", 0);
    c.head_type = f.string("model.head_type", {"dpt", "linear"});
    c.dpt_output_channel = f.integer("model.dpt_output_channel", 1);
    c.dpt_depth_mode = f.mode("model.dpt_depth_mode");
    c.dpt_conf_mode = f.mode("model.dpt_conf_mode");
    c.patch_size = f.integer("model.patch_size", 1);

    // Relations the reference model relies on (reference-model.md sections 3 and 6.4).
    NEMO_CHECK(c.img_size % c.patch_size == 0, "config of ", source, ": dataset.img_size ",
               c.img_size, " is not a multiple of model.patch_size ", c.patch_size);
    NEMO_CHECK(c.pos_enc_length % 6 == 0, "config of ", source, ": model.pos_enc_length ",
               c.pos_enc_length, " is not a multiple of 6");
    return c;
}

namespace {
json bound_json(double v) {
    if (std::isnan(v)) return "nan";
    if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
    return v;
}
json mode_json(const OutputMode& m) { return json::array({m.name, bound_json(m.vmin), bound_json(m.vmax)}); }
}  // namespace

std::string ModelConfig::to_json() const {
    const json model = {{"backbone_name", backbone_name},
                        {"backbone_type", backbone_type},
                        {"backbone_out_dim", backbone_out_dim},
                        {"pos_enc_length", pos_enc_length},
                        {"encoder_layers", encoder_layers},
                        {"lifting_decoder_layers", lifting_decoder_layers},
                        {"lifting_cross_attention_layers", lifting_cross_attention_layers},
                        {"lifting_self_attention_layers", lifting_self_attention_layers},
                        {"norm_first", norm_first},
                        {"use_flash_attn", use_flash_attn},
                        {"decoder_layers", decoder_layers},
                        {"cross_attention_layers", cross_attention_layers},
                        {"self_attention_layers", self_attention_layers},
                        {"head_type", head_type},
                        {"dpt_output_channel", dpt_output_channel},
                        {"dpt_depth_mode", mode_json(dpt_depth_mode)},
                        {"dpt_conf_mode", mode_json(dpt_conf_mode)},
                        {"patch_size", patch_size}};
    return json{{"dataset", {{"img_size", img_size}}}, {"model", model}}.dump();
}

}  // namespace nemo::weights
