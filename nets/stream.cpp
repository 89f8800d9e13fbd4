#include "nets/stream.hpp"

#include "core/error.hpp"

namespace nemo {

Stream::Stream(Model model, std::vector<NemoObject> nemos, bool force)
    : model_(std::move(model)), nemos_(std::move(nemos)) {
    NEMO_CHECK(!nemos_.empty(), "stream: no NeMO given");
    memories_.reserve(nemos_.size());
    for (const NemoObject& n : nemos_) memories_.push_back(model_.project(n, force));
}

DecodedMaps Stream::decode(std::span<const Tensor> crops, const Model::DecodeOptions& options) const {
    NEMO_CHECK(!options.force, "stream: force is given when the stream is made, not per frame");
    return model_.decode(memories_, crops, options);
}

}  // namespace nemo
