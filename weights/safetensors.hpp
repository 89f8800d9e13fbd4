#pragma once
// safetensors files (https://huggingface.co/docs/safetensors): an 8-byte little-endian
// header length, a JSON header {name: {dtype, shape, data_offsets}, "__metadata__": {..}},
// then the data. Read through mmap, validated in full before any tensor is handed out.
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/tensor.hpp"

namespace nemo::weights {

enum class DType { F32, F16, BF16, I8 };  // I8: the int8 panels of pre-packed files
const char* dtype_name(DType d);
size_t dtype_size(DType d);

struct TensorInfo {
    std::string name;
    DType dtype;
    std::vector<int64_t> shape;
    uint64_t begin = 0, end = 0;  // byte range inside the data area
};

class SafeTensorsFile {
public:
    // Maps and validates the file; throws nemo::Error naming the file and the problem.
    static SafeTensorsFile open(const std::string& path);
    // The same checks on a file's bytes held in memory (tests, fuzzing); `name` stands
    // for the path in errors.
    static SafeTensorsFile from_bytes(std::vector<uint8_t> bytes, const std::string& name);

    const std::string& path() const;
    bool contains(const std::string& name) const;
    // Throws naming the file and the tensor when absent.
    const TensorInfo& info(const std::string& name) const;
    // Tensor names ordered by their position in the data area.
    std::vector<std::string> names() const;
    // The tensor converted to float32 (F16/BF16 widened exactly).
    Tensor load(const std::string& name) const;
    // As load(), and checks the shape (-1 in `shape` matches any size).
    Tensor load(const std::string& name, std::span<const int64_t> shape) const;
    Tensor load(const std::string& name, std::initializer_list<int64_t> shape) const {
        return load(name, std::span<const int64_t>(shape.begin(), shape.size()));
    }
    // As load(name, shape), but an F32 tensor stored 4-byte aligned comes without a copy:
    // it aliases the file's mapping and keeps it mapped while it lives (the mapping is
    // private, so a write to it never reaches the file). Its pages are mapped in one call
    // when the view is made and given back when the last copy of it goes, so a model load
    // that packs and drops each weight holds about one tensor of the file at a time.
    Tensor view(const std::string& name, std::span<const int64_t> shape) const;
    // The tensor's bytes as stored, without a copy (a pre-packed file's panels); the file
    // stays mapped while the pointer or a copy of it lives.
    std::shared_ptr<const uint8_t> bytes(const std::string& name) const;
    // Copies `bytes` (a span of the data area, as bytes() points into) to dst: for a mapped
    // file through the file itself (pread), so that no page of the mapping enters this
    // process (a pass over data that should stay out of the RSS until it is used).
    void read_into(std::span<const uint8_t> bytes, uint8_t* dst) const;
    const std::map<std::string, std::string>& metadata() const;
    std::optional<std::string> metadata(const std::string& key) const;
    // Raw bytes of the data area (for fingerprints).
    std::span<const uint8_t> data_area() const;
    // 16 lowercase hex digits identifying the file's content: a 64-bit hash (our own,
    // "nemo-fp1": four interleaved multiply-rotate lanes over 8-byte little-endian words,
    // then the tail and the lengths, then a final avalanche; see safetensors.cpp) of the
    // header bytes followed by the data area. The same bytes give the same digest on every
    // run and machine; any changed tensor value, dtype, name or metadata changes it. Not
    // cryptographic. Computed once per file (one pass over the data), then cached.
    std::string fingerprint() const;
    // The header's bytes (its JSON: names, dtypes, shapes, offsets, metadata).
    std::span<const uint8_t> header_bytes() const;

    struct Impl;

private:
    std::shared_ptr<const Impl> impl_;
};

// 16 lowercase hex digits of the fingerprint's hash ("nemo-fp1") over `bytes`.
std::string digest_hex(std::span<const uint8_t> bytes);

// Collects tensors and metadata, then writes them to a temporary file next to
// the target and renames it into place, so a failure never leaves a half file.
class SafeTensorsWriter {
public:
    // Keeps a handle to `t`, not a copy: its values at write() time are written.
    void add(const std::string& name, const Tensor& t, DType dtype = DType::F32);
    // Bytes already in `dtype` (size: the shape's elements times its size), written as
    // they are; `data` is kept, not copied.
    void add_bytes(const std::string& name, DType dtype, std::vector<int64_t> shape,
                   std::shared_ptr<const uint8_t> data);
    // The data area starts at a multiple of `bytes` in the file (header padded with spaces,
    // which the format allows), so tensors at such offsets inside it are aligned when the
    // file is mapped. Default 8.
    void align_data(size_t bytes);
    void set_metadata(const std::string& key, const std::string& value);
    // The written file leaves the page cache (AtomicFile::evict_on_commit): for a file
    // that is mapped later and read whole, such as a pre-packed one.
    void evict_after_write() { evict_ = true; }
    void write(const std::string& path) const;

private:
    struct Entry {
        std::string name;
        Tensor tensor;
        DType dtype;
        std::vector<int64_t> shape;           // add_bytes only
        std::shared_ptr<const uint8_t> raw;   // add_bytes only
        uint64_t bytes() const;
    };
    std::vector<Entry> entries_;
    size_t align_ = 8;
    bool evict_ = false;
    std::map<std::string, std::string> metadata_;
};

}  // namespace nemo::weights
