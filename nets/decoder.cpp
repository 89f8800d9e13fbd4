#include "nets/decoder.hpp"

#include <algorithm>

#include "core/error.hpp"

namespace nemo::nets {
namespace {

// Layers the published code builds but never runs (zip of unequal lists) are not errors.
void ignore_layers_from(weights::Loader& loader, const std::string& prefix, int first,
                        int count) {
    for (int i = first; i < count; ++i) {
        const std::string p = prefix + std::to_string(i) + ".";
        for (const std::string& name : loader.names())
            if (name.rfind(p, 0) == 0) loader.ignore(name);
    }
}

}  // namespace

TokenDecoder TokenDecoder::load(weights::Loader& loader, const std::string& prefix,
                                const weights::ModelConfig& config) {
    const std::string& path = loader.file().path();
    const std::string dec = prefix + "decoder.", ca = prefix + "cross_attention.",
                      sa = prefix + "self_attention.";
    const int n_dec = loader.count_indexed(dec), n_ca = loader.count_indexed(ca),
              n_sa = loader.count_indexed(sa);
    NEMO_CHECK(n_dec == config.decoder_layers && n_ca == config.cross_attention_layers &&
                   n_sa == config.self_attention_layers,
               path, ": config says ", config.decoder_layers, " decoder, ",
               config.cross_attention_layers, " cross, ", config.self_attention_layers,
               " self layers, the tensors hold ", n_dec, " (", dec, "*), ", n_ca, " (", ca,
               "*), ", n_sa, " (", sa, "*)");
    const int pairs = std::min(n_ca, n_sa);

    TokenDecoder td;
    for (int i = 0; i < n_dec; ++i)
        td.decoder_.push_back(
            DecoderLayer::load(loader, dec + std::to_string(i), config.norm_first));
    for (int i = 0; i < pairs; ++i) {
        td.cross_.push_back(CrossLayer::load(loader, ca + std::to_string(i), config.norm_first));
        td.self_.push_back(SelfLayer::load(loader, sa + std::to_string(i), config.norm_first));
    }
    ignore_layers_from(loader, ca, pairs, n_ca);
    ignore_layers_from(loader, sa, pairs, n_sa);
    NEMO_CHECK(td.kept_maps() > 0, path, ": the decoder has no layers under ", prefix);

    // One width through the stack (the tensors' shapes fix it; the loader checks them).
    td.dim_ = n_dec > 0 ? td.decoder_[0].self_attn.d : td.cross_[0].multihead_attn.d;
    td.ffn_ = n_dec > 0 ? td.decoder_[0].linear1.out : td.cross_[0].linear1.out;
    for (const auto& l : td.decoder_)
        NEMO_CHECK(l.self_attn.d == td.dim_ && l.linear1.out == td.ffn_, path, ": ", dec,
                   "* layers differ in width");
    for (size_t i = 0; i < td.cross_.size(); ++i)
        NEMO_CHECK(td.cross_[i].multihead_attn.d == td.dim_ &&
                       td.self_[i].self_attn.d == td.dim_ && td.cross_[i].linear1.out == td.ffn_ &&
                       td.self_[i].linear1.out == td.ffn_,
                   path, ": ", ca, i, " / ", sa, i, " differ in width from the decoder stack");
    return td;
}

TokenDecoder::Memory TokenDecoder::project_memory(const Tensor& features) const {
    NEMO_CHECK(features.dim() == 2 && features.size(1) == dim_,
               "decoder: NeMO features must be [n, ", dim_, "], got ", features.shape_str());
    Memory m;
    m.points = features.size(0);
    for (const auto& l : decoder_) m.layers.push_back(l.project_memory(features));
    for (const auto& l : cross_) m.layers.push_back(l.project_memory(features));
    return m;
}

std::vector<Tensor> TokenDecoder::forward(const Tensor& tokens,
                                          std::span<const Memory* const> memories) const {
    NEMO_CHECK(tokens.dim() == 3 && tokens.size(2) == dim_,
               "decoder: tokens must be [B, g*g, ", dim_, "], got ", tokens.shape_str());
    const int64_t B = tokens.size(0), n = tokens.size(1);
    NEMO_CHECK(memories.size() == size_t(B) || memories.size() == 1, "decoder: ",
               memories.size(), " NeMO memories for ", B, " token blocks");
    const size_t memory_layers = decoder_.size() + cross_.size();
    for (const Memory* m : memories)
        NEMO_CHECK(m && m->layers.size() == memory_layers,
                   "decoder: a NeMO memory was not projected by this decoder");

    // Per memory layer, the K/V each block attends to: always one pointer per block, since
    // the layers take the block count from the number of memories.
    std::vector<const MultiheadAttention::Memory*> kv(static_cast<size_t>(B));
    auto layer_memories = [&](size_t layer) {
        for (size_t b = 0; b < kv.size(); ++b)
            kv[b] = &memories[memories.size() == 1 ? 0 : b]->layers[layer];
        return std::span<const MultiheadAttention::Memory* const>(kv);
    };

    std::vector<Tensor> kept;
    Tensor x = tokens.reshape({B * n, dim_});
    size_t layer = 0;
    for (const auto& l : decoder_) {
        x = l.forward(x, layer_memories(layer++));
        kept.push_back(x.reshape({B, n, dim_}));
    }
    for (size_t i = 0; i < cross_.size(); ++i) {
        x = cross_[i].forward(x, layer_memories(layer++));
        kept.push_back(x.reshape({B, n, dim_}));
        x = self_[i].forward(x, B);
        kept.push_back(x.reshape({B, n, dim_}));
    }
    return kept;
}

double TokenDecoder::memory_flops(int64_t n) const {
    // K and V: two d x d projections of every point, per memory layer.
    return double(decoder_.size() + cross_.size()) * 2.0 * double(n) * double(dim_) *
           double(2 * dim_);
}

double TokenDecoder::query_flops(int64_t tokens, int64_t n) const {
    const double T = double(tokens), d = double(dim_), N = double(n);
    const double ffn = 4.0 * T * d * double(ffn_);
    const double self = 2.0 * T * d * 4.0 * d + 4.0 * T * T * d;  // qkv + out, scores + mix
    const double cross = 2.0 * T * d * 2.0 * d + 4.0 * T * N * d;  // q + out, scores + mix
    return double(decoder_.size()) * (self + cross + ffn) +
           double(cross_.size()) * (cross + ffn + self + ffn);
}

}  // namespace nemo::nets
