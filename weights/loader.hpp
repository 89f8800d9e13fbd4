#pragma once
// Fills module structs from a weights file by name. Problems (missing tensor,
// wrong shape) are collected rather than thrown one by one, so a user sees
// every mismatch of a checkpoint at once when finish() throws.
#include <set>
#include <string>
#include <vector>

#include "core/tensor.hpp"
#include "kernels/gemm.hpp"
#include "weights/safetensors.hpp"

namespace nemo::weights {

class Loader {
public:
    // precision: how the modules pack their weights (the model's load option).
    explicit Loader(const SafeTensorsFile& file,
                    kernels::Precision precision = kernels::Precision::f32)
        : file_(file), precision_(precision) {}

    // The tensor `name`, checked against `shape` (-1 matches any size). On a problem,
    // records it and returns a zero tensor of the expected shape (sizes -1 -> 1).
    Tensor take(const std::string& name, std::vector<int64_t> shape);
    // As take(), without a copy where the file allows (SafeTensorsFile::view): for weights
    // that are packed and dropped during loading; never keep the result in a module.
    Tensor take_view(const std::string& name, std::vector<int64_t> shape);
    // The tensor if present (shape checked), else an undefined Tensor. Absence is no error.
    Tensor take_optional(const std::string& name, std::vector<int64_t> shape);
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

private:
    Tensor take(const std::string& name, std::vector<int64_t> shape, bool view);

    const SafeTensorsFile& file_;
    kernels::Precision precision_;
    std::vector<std::string> problems_;
    std::set<std::string> used_;
};

}  // namespace nemo::weights
