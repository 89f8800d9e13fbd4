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

    // One frame, as RGB crops [h, w, 3] in [0, 1] of any size, against the NeMOs as
    // Model::decode pairs them (options.nemo_of: crop i against NeMO nemo_of[i]; empty:
    // every crop against every NeMO). options.force must be false: the NeMOs were checked
    // when the stream was made.
    DecodedMaps decode(std::span<const Tensor> crops, const Model::DecodeOptions& options = {}) const;

private:
    Model model_;
    std::vector<NemoObject> nemos_;
    std::vector<Model::Memory> memories_;
};

}  // namespace nemo
