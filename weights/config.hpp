#pragma once
// The checkpoint's config (hyper_parameters.config), as stored in a weights file's
// "config" metadata (JSON, same field names). Non-finite numbers are stored as the
// strings "inf", "-inf", "nan" since JSON has no literal for them.
#include <string>

namespace nemo::weights {

struct OutputMode {
    std::string name;  // e.g. "tanh", "linear", "exp", "sigmoid", "square"
    double vmin = 0, vmax = 0;
};

struct ModelConfig {
    int img_size = 0;             // dataset.img_size
    std::string backbone_name;    // model.backbone_name ("dinov2")
    std::string backbone_type;    // vits14 | vitb14 | vitl14 | vitg14
    int backbone_out_dim = 0;
    int pos_enc_length = 0;       // 0: no positional encoding
    int encoder_layers = 0;
    int lifting_decoder_layers = 0;
    int lifting_cross_attention_layers = 0;
    int lifting_self_attention_layers = 0;
    bool norm_first = false;
    bool use_flash_attn = false;
    int decoder_layers = 0;
    int cross_attention_layers = 0;
    int self_attention_layers = 0;
    std::string head_type;        // dpt | linear
    int dpt_output_channel = 0;
    OutputMode dpt_depth_mode;
    OutputMode dpt_conf_mode;
    int patch_size = 0;

    // Parses and checks the JSON; errors name `source` (usually the weights file).
    static ModelConfig from_json(const std::string& json, const std::string& source);
    // The fields above as the checkpoint names them ({"dataset": {...}, "model": {...}}),
    // what from_json reads back.
    std::string to_json() const;
};

}  // namespace nemo::weights
