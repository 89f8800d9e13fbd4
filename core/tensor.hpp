#pragma once
// A float32 tensor: up to 5 dims, contiguous, row-major, 64-byte aligned storage.
// A Tensor is a handle: copies and views share storage (like torch.Tensor);
// clone() makes a deep copy. Views along the first axis (operator[], slice) and
// reshape() are free.
#include <array>
#include <cstdint>
#include <initializer_list>
#include <memory>
#include <span>
#include <string>
#include <vector>

namespace nemo {

// 64-byte aligned storage for n floats, uninitialised (blocks of 2 MiB and more: their
// own huge-page mapping; when freed, kept for reuse up to 256 MiB in all, the rest
// returned to the system); what every Tensor and packed weight lives in. Throws
// nemo::Error when out of memory.
std::shared_ptr<float[]> allocate_floats(int64_t n);
// Returns the freed blocks allocate_floats keeps to the system.
void release_cached_blocks();

// Index of the first NaN or Inf in v, or -1. Runs at memory speed (a blockwise exponent
// test that vectorizes), since it passes over every weight of a model at load.
int64_t first_non_finite(std::span<const float> v);

class Tensor {
public:
    static constexpr int kMaxDims = 5;
    static constexpr size_t kAlignment = 64;

    Tensor() = default;
    // Zero-filled tensor of the given shape.
    explicit Tensor(std::span<const int64_t> shape);
    Tensor(std::initializer_list<int64_t> shape)
        : Tensor(std::span<const int64_t>(shape.begin(), shape.size())) {}
    explicit Tensor(const std::vector<int64_t>& shape)
        : Tensor(std::span<const int64_t>(shape.data(), shape.size())) {}

    // Uninitialised storage, for outputs that a kernel overwrites entirely.
    static Tensor empty(std::span<const int64_t> shape);
    static Tensor empty(std::initializer_list<int64_t> shape) {
        return empty(std::span<const int64_t>(shape.begin(), shape.size()));
    }
    static Tensor empty(const std::vector<int64_t>& shape) {
        return empty(std::span<const int64_t>(shape.data(), shape.size()));
    }
    // A tensor over memory it does not own (a weights file's mapping), which `owner` keeps
    // alive as long as the tensor or a view of it lives. No copy is made.
    static Tensor alias(std::shared_ptr<const void> owner, const float* data,
                        std::span<const int64_t> shape);
    // A tensor holding a copy of `values` (size must match the shape).
    static Tensor from(std::initializer_list<int64_t> shape, std::span<const float> values);
    static Tensor from(const std::vector<int64_t>& shape, std::span<const float> values);

    bool defined() const { return storage_ != nullptr; }
    int dim() const { return ndim_; }
    // size(i) accepts negative i counting from the last axis.
    int64_t size(int i) const;
    std::vector<int64_t> shape() const { return {shape_.begin(), shape_.begin() + ndim_}; }
    std::span<const int64_t> shape_span() const { return {shape_.data(), size_t(ndim_)}; }
    int64_t numel() const { return numel_; }
    std::string shape_str() const;

    float* data() { return storage_.get() + offset_; }
    const float* data() const { return storage_.get() + offset_; }
    std::span<float> values() { return {data(), size_t(numel_)}; }
    std::span<const float> values() const { return {data(), size_t(numel_)}; }

    // View of row i along the first axis (drops that axis).
    Tensor operator[](int64_t i) const;
    // View of rows [begin, end) along the first axis (keeps the axis).
    Tensor slice(int64_t begin, int64_t end) const;
    // View with a new shape of the same element count; one entry may be -1.
    Tensor reshape(std::span<const int64_t> shape) const;
    Tensor reshape(std::initializer_list<int64_t> shape) const {
        return reshape(std::span<const int64_t>(shape.begin(), shape.size()));
    }
    Tensor reshape(const std::vector<int64_t>& shape) const {
        return reshape(std::span<const int64_t>(shape.data(), shape.size()));
    }
    Tensor clone() const;
    // Shares storage with `other` (same tensor handle or a view of it).
    bool shares_storage(const Tensor& other) const { return storage_ == other.storage_; }

private:
    std::shared_ptr<float[]> storage_;
    int64_t offset_ = 0;
    int64_t numel_ = 0;
    std::array<int64_t, kMaxDims> shape_{};
    int ndim_ = 0;

    void set_shape(std::span<const int64_t> shape);
};

// Concatenates tensors along the first axis (all other dims must match).
Tensor cat0(std::span<const Tensor> parts);

}  // namespace nemo
