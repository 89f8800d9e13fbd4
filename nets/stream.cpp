#include "nets/stream.hpp"

#include "core/error.hpp"
#include "nets/preprocess.hpp"

namespace nemo {

Stream::Stream(Model model, std::vector<NemoObject> nemos, bool force)
    : model_(std::move(model)), nemos_(std::move(nemos)) {
    NEMO_CHECK(!nemos_.empty(), "stream: no NeMO given");
    memories_.reserve(nemos_.size());
    for (const NemoObject& n : nemos_) memories_.push_back(model_.project(n, force));
}

DecodedMaps Stream::run(std::span<const Tensor> crops, std::span<const int64_t> nemo_of,
                        std::span<const int64_t> query_of) const {
    NEMO_CHECK(!crops.empty(), "stream: no crops given");
    std::vector<const Model::Memory*> memories;
    for (int64_t k : nemo_of) {
        NEMO_CHECK(k >= 0 && k < size(), "stream: NeMO ", k, " out of range (", size(), " NeMOs)");
        memories.push_back(&memories_[size_t(k)]);
    }
    return model_.decode_preprocessed(preprocess_images(crops, model_.image_size()), memories,
                                      query_of);
}

DecodedMaps Stream::decode(std::span<const Tensor> crops) const {
    NEMO_CHECK(crops.size() == 1 || int64_t(crops.size()) == size(), "stream: ", crops.size(),
               " crops for ", size(), " NeMOs (give one crop, or one per NeMO)");
    std::vector<int64_t> nemo_of, query_of;
    for (int64_t k = 0; k < size(); ++k) {
        nemo_of.push_back(k);
        query_of.push_back(crops.size() == 1 ? 0 : k);
    }
    return run(crops, nemo_of, query_of);
}

DecodedMaps Stream::decode(std::span<const Tensor> crops, std::span<const int64_t> nemo_of) const {
    NEMO_CHECK(crops.size() == nemo_of.size(), "stream: ", crops.size(), " crops for ",
               nemo_of.size(), " NeMO indices");
    std::vector<int64_t> query_of;
    for (int64_t i = 0; i < int64_t(crops.size()); ++i) query_of.push_back(i);
    return run(crops, nemo_of, query_of);
}

DecodedMaps Stream::decode_with(int64_t k, std::span<const Tensor> crops) const {
    return decode(crops, std::vector<int64_t>(crops.size(), k));
}

}  // namespace nemo
