#pragma once
// Fills module structs from a weights file by name. Problems (missing tensor,
// wrong shape) are collected rather than thrown one by one, so a user sees
// every mismatch of a checkpoint at once when finish() throws.
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <type_traits>
#include <vector>

#include "core/error.hpp"
#include "core/tensor.hpp"
#include "kernels/gemm.hpp"
#include "kernels/packed_io.hpp"
#include "weights/prepacked.hpp"
#include "weights/safetensors.hpp"

namespace nemo::weights {

class Loader {
public:
    // precision: how the modules pack their weights (the model's load option). A
    // pre-packed file (weights/prepacked.hpp) is read as one. sink: records every packed
    // operator (`nemo pack`).
    explicit Loader(const SafeTensorsFile& file,
                    kernels::Precision precision = kernels::Precision::f32,
                    kernels::PackSink* sink = nullptr);

    // A packed operator (kernels::PackedWeights, std::vector<float> or a type with
    // store()/restore()) under `key` (its parts are named key + '@' + part, never a
    // checkpoint name): from a pre-packed file, restored without reading the
    // checkpoint tensors it was made from; otherwise made by make() (and recorded when
    // there is a sink). Tensors taken only inside a make() are what a pre-packed file
    // leaves out, so make() must take every tensor the operator is made from.
    template <class T, class Make>
    T packed(const std::string& key, Make&& make);

    // The tensor `name`, checked against `shape` (-1 matches any size). On a problem,
    // records it and returns a zero tensor of the expected shape (sizes -1 -> 1).
    Tensor take(const std::string& name, std::vector<int64_t> shape);
    // As take(), without a copy where the file allows (SafeTensorsFile::view): for weights
    // that are packed and dropped during loading; never keep the result in a module.
    Tensor take_view(const std::string& name, std::vector<int64_t> shape);
    // The tensor if present (shape checked), else an undefined Tensor. Absence is no error.
    Tensor take_optional(const std::string& name, std::vector<int64_t> shape);
    // Names, presence and shapes of the checkpoint's tensors, including those a pre-packed
    // file folded into packed operators.
    const std::vector<std::string>& names() const;
    bool contains(const std::string& name) const;
    std::optional<std::vector<int64_t>> shape(const std::string& name) const;
    // True if any tensor name starts with `prefix`.
    bool has_prefix(const std::string& prefix) const;
    // Counts i = 0, 1, ... while some tensor starts with prefix + i + ".".
    int count_indexed(const std::string& prefix) const;
    // Marks tensors as known-but-unused (e.g. mask_token), so finish() does not list them.
    void ignore(const std::string& name);
    // Throws one nemo::Error listing every problem recorded; no-op when there were none.
    void finish() const;
    const SafeTensorsFile& file() const { return file_; }
    kernels::Precision precision() const { return precision_; }
    // The pre-packed file's record, or null for a checkpoint.
    const PrepackedSource* prepacked() const { return source_.get(); }
    // Tensors taken outside every make(): what a pre-packed file keeps as they are.
    const std::set<std::string>& kept() const { return kept_; }

private:
    Tensor take(const std::string& name, std::vector<int64_t> shape, bool view);

    const SafeTensorsFile& file_;
    kernels::Precision precision_;
    kernels::PackSink* sink_ = nullptr;
    std::unique_ptr<PrepackedSource> source_;
    std::vector<std::string> names_;  // names(), made once
    int making_ = 0;  // depth of make() calls running
    std::vector<std::string> problems_;
    std::set<std::string> used_, kept_;
};

template <class T, class Make>
T Loader::packed(const std::string& key, Make&& make) {
    if (source_) {
        try {
            if constexpr (std::is_same_v<T, kernels::PackedWeights>)
                return source_->weights(key + "@packed");
            else if constexpr (std::is_same_v<T, std::vector<float>>)
                return source_->floats(key + "@packed", -1);
            else return T::restore(*source_, key);
        } catch (const Error& e) {
            problems_.push_back(e.what());
            return T{};
        }
    }
    struct Depth {
        int& d;
        explicit Depth(int& x) : d(++x) {}
        ~Depth() { --d; }
    };
    T t = [&] {
        Depth depth(making_);
        return make();
    }();
    if (sink_) {
        if constexpr (std::is_same_v<T, kernels::PackedWeights>) sink_->weights(key + "@packed", t);
        else if constexpr (std::is_same_v<T, std::vector<float>>) sink_->floats(key + "@packed", t);
        else t.store(*sink_, key);
    }
    return t;
}

}  // namespace nemo::weights
