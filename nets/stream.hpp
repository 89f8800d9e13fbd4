#pragma once
// A stream of frames (a video, a camera) decoded against several NeMOs: one call per
// frame. Each NeMO is checked and its K/V are projected once, when the stream is made,
// and kept for every frame; a frame costs the backbone once per crop and the token
// decoder and head once per NeMO.
#include <cstdint>
#include <span>
#include <vector>

#include "nets/model.hpp"

namespace nemo {

class Stream {
public:
    // `force`: accept NeMOs encoded with other weights (as Model::decode).
    Stream(Model model, std::vector<NemoObject> nemos, bool force = false);

    int64_t size() const { return int64_t(nemos_.size()); }
    const Model& model() const { return model_; }
    const NemoObject& nemo(int64_t k) const { return nemos_.at(size_t(k)); }

    // One frame, as RGB crops [h, w, 3] in [0, 1] of any size (preprocessed here). One
    // crop: decoded against every NeMO, row k = NeMO k. size() crops: crop k against NeMO k
    // only, row k (each object cropped around its own box).
    DecodedMaps decode(std::span<const Tensor> crops) const;
    // Crop i against NeMO nemo_of[i], row i (objects that have a box this frame).
    DecodedMaps decode(std::span<const Tensor> crops, std::span<const int64_t> nemo_of) const;
    // Either of the above (nemo_of empty: the first); its time by stage into *times if given.
    DecodedMaps decode_timed(std::span<const Tensor> crops, std::span<const int64_t> nemo_of,
                             Model::DecodeTimes* times) const;
    // Crops against NeMO k alone, row i = crop i (detection windows of one object).
    DecodedMaps decode_with(int64_t k, std::span<const Tensor> crops) const;

private:
    DecodedMaps run(std::span<const Tensor> crops, std::span<const int64_t> nemo_of,
                    std::span<const int64_t> query_of, Model::DecodeTimes* times = nullptr) const;
    // Block b decodes crop query_of[b] against NeMO blocks[b], as decode_timed says.
    void blocks(size_t crops, std::span<const int64_t> nemo_of, std::vector<int64_t>& blocks,
                std::vector<int64_t>& query_of) const;

    Model model_;
    std::vector<NemoObject> nemos_;
    std::vector<Model::Memory> memories_;
};

}  // namespace nemo
