#include "nets/stream.hpp"

#include "core/error.hpp"
#include "core/timer.hpp"
#include "nets/preprocess.hpp"

namespace nemo {

Stream::Stream(Model model, std::vector<NemoObject> nemos, bool force)
    : model_(std::move(model)), nemos_(std::move(nemos)) {
    NEMO_CHECK(!nemos_.empty(), "stream: no NeMO given");
    memories_.reserve(nemos_.size());
    for (const NemoObject& n : nemos_) memories_.push_back(model_.project(n, force));
}

DecodedMaps Stream::run(std::span<const Tensor> crops, std::span<const int64_t> nemo_of,
                        std::span<const int64_t> query_of, Model::DecodeTimes* times) const {
    NEMO_CHECK(!crops.empty(), "stream: no crops given");
    std::vector<const Model::Memory*> memories;
    for (int64_t k : nemo_of) {
        NEMO_CHECK(k >= 0 && k < size(), "stream: NeMO ", k, " out of range (", size(), " NeMOs)");
        memories.push_back(&memories_[size_t(k)]);
    }
    Stopwatch clock;
    const Tensor queries = preprocess_images(crops, model_.image_size());
    if (times) times->preprocess = clock.seconds();
    return model_.decode_preprocessed(queries, memories, query_of, times);
}

void Stream::blocks(size_t crops, std::span<const int64_t> nemo_of, std::vector<int64_t>& blocks,
                    std::vector<int64_t>& query_of) const {
    if (nemo_of.empty()) {
        NEMO_CHECK(crops == 1 || int64_t(crops) == size(), "stream: ", crops, " crops for ",
                   size(), " NeMOs (give one crop, or one per NeMO)");
        for (int64_t k = 0; k < size(); ++k) {
            blocks.push_back(k);
            query_of.push_back(crops == 1 ? 0 : k);
        }
        return;
    }
    NEMO_CHECK(crops == nemo_of.size(), "stream: ", crops, " crops for ", nemo_of.size(),
               " NeMO indices");
    blocks.assign(nemo_of.begin(), nemo_of.end());
    for (int64_t i = 0; i < int64_t(crops); ++i) query_of.push_back(i);
}

DecodedMaps Stream::decode(std::span<const Tensor> crops) const {
    return decode_timed(crops, {}, nullptr);
}

DecodedMaps Stream::decode(std::span<const Tensor> crops, std::span<const int64_t> nemo_of) const {
    NEMO_CHECK(crops.size() == nemo_of.size(), "stream: ", crops.size(), " crops for ",
               nemo_of.size(), " NeMO indices");
    return decode_timed(crops, nemo_of, nullptr);
}

DecodedMaps Stream::decode_timed(std::span<const Tensor> crops, std::span<const int64_t> nemo_of,
                                 Model::DecodeTimes* times) const {
    std::vector<int64_t> b, query_of;
    blocks(crops.size(), nemo_of, b, query_of);
    return run(crops, b, query_of, times);
}

DecodedMaps Stream::decode_with(int64_t k, std::span<const Tensor> crops) const {
    return decode(crops, std::vector<int64_t>(crops.size(), k));
}

}  // namespace nemo
