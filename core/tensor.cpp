#include "core/tensor.hpp"

#include <sys/mman.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <new>

#include "core/error.hpp"

namespace nemo {
namespace {

// Blocks this large start on a 2 MiB boundary and ask for transparent huge pages: a
// model's weights and activations are touched once each, and a page fault per 4 KiB
// otherwise costs more than writing them.
constexpr size_t kHugePage = size_t(2) << 20;

// Freed big blocks kept for the next big allocations, up to kCachedBytes in all: a fresh
// mapping costs a page fault and the kernel's zeroing per huge page on first touch (about
// 5 % of a vitb14 decode), and a forward pass frees and takes blocks of the same few sizes
// over and over. A block serves a request of at least half its size (the smallest such);
// one that does not fit under the bound is unmapped.
constexpr size_t kCachedBytes = size_t(256) << 20;

struct BlockCache {
    std::mutex mu;
    std::multimap<size_t, void*> blocks;  // mapping size -> start
    size_t total = 0;
};

BlockCache& block_cache() {
    static BlockCache* cache = new BlockCache;  // never destroyed: blocks outlive statics
    return *cache;
}

// A cached block of at least `bytes` and at most twice that, or {null, 0}.
std::pair<void*, size_t> take_cached(size_t bytes) {
    BlockCache& c = block_cache();
    std::lock_guard<std::mutex> lock(c.mu);
    const auto it = c.blocks.lower_bound(bytes);
    if (it == c.blocks.end() || it->first / 2 > bytes) return {nullptr, 0};
    const std::pair<void*, size_t> block{it->second, it->first};
    c.total -= it->first;
    c.blocks.erase(it);
    return block;
}

void give_back(void* p, size_t bytes) {
    {
        BlockCache& c = block_cache();
        std::lock_guard<std::mutex> lock(c.mu);
        if (c.total + bytes <= kCachedBytes) {
            c.blocks.emplace(bytes, p);
            c.total += bytes;
            return;
        }
    }
    ::munmap(p, bytes);
}

std::shared_ptr<float[]> big_block(void* p, size_t bytes) {
    return std::shared_ptr<float[]>(static_cast<float*>(p),
                                    [bytes](float* q) { give_back(q, bytes); });
}

}  // namespace

void release_cached_blocks() {
    BlockCache& c = block_cache();
    std::lock_guard<std::mutex> lock(c.mu);
    for (const auto& [bytes, p] : c.blocks) ::munmap(p, bytes);
    c.blocks.clear();
    c.total = 0;
}

std::shared_ptr<float[]> allocate_floats(int64_t n) {
    // Round the byte count up to the alignment; never 0.
    size_t bytes = std::max<size_t>(size_t(n) * sizeof(float), 1);
    bytes = (bytes + Tensor::kAlignment - 1) / Tensor::kAlignment * Tensor::kAlignment;
#ifdef __SANITIZE_ADDRESS__
    constexpr bool kHeapOnly = true;  // so ASan checks the bounds of every block
#else
    constexpr bool kHeapOnly = false;
#endif
    if (bytes < kHugePage || kHeapOnly) {
        void* p = nullptr;
        if (::posix_memalign(&p, Tensor::kAlignment, bytes) != 0)
            fail("out of memory allocating ", n, " floats (", bytes >> 10, " KiB)");
        return std::shared_ptr<float[]>(static_cast<float*>(p), [](float* q) { std::free(q); });
    }
    // A big block is its own mapping, given back to the system when freed: from the heap,
    // blocks freed between long-lived ones (a load's temporaries between packed weights)
    // stay in the process. Over-mapped by 2 MiB to start on a huge-page boundary.
    // Whole small pages only: the tail past the last 2 MiB boundary takes no huge page.
    constexpr size_t kPage = 4096;
    bytes = (bytes + kPage - 1) / kPage * kPage;
    if (const auto [p, size] = take_cached(bytes); p) return big_block(p, size);
    void* m = ::mmap(nullptr, bytes + kHugePage, PROT_READ | PROT_WRITE,
                     MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (m == MAP_FAILED) fail("out of memory allocating ", n, " floats (", bytes >> 20, " MiB)");
    const uintptr_t base = uintptr_t(m);
    const uintptr_t start = (base + kHugePage - 1) / kHugePage * kHugePage;
    if (start > base) ::munmap(m, start - base);
    if (const uintptr_t end = start + bytes, map_end = base + bytes + kHugePage; map_end > end)
        ::munmap(reinterpret_cast<void*>(end), map_end - end);
#ifdef MADV_HUGEPAGE
    ::madvise(reinterpret_cast<void*>(start), bytes, MADV_HUGEPAGE);  // a hint: failure is harmless
#endif
    return big_block(reinterpret_cast<void*>(start), bytes);
}

int64_t first_non_finite(std::span<const float> v) {
    constexpr size_t kBlock = 1024;
    for (size_t b = 0; b < v.size(); b += kBlock) {
        const size_t e = std::min(v.size(), b + kBlock);
        uint32_t all_ones_exponent = 0;
        for (size_t i = b; i < e; ++i) {
            uint32_t bits;
            std::memcpy(&bits, &v[i], 4);
            all_ones_exponent |= uint32_t((bits & 0x7f800000u) == 0x7f800000u);
        }
        if (all_ones_exponent)
            for (size_t i = b; i < e; ++i)
                if (!std::isfinite(v[i])) return int64_t(i);
    }
    return -1;
}

void Tensor::set_shape(std::span<const int64_t> shape) {
    NEMO_CHECK(shape.size() <= size_t(kMaxDims), "tensor shape ", nemo::shape_str(shape),
               " has more than ", kMaxDims, " dims");
    int64_t n = 1;
    for (int64_t d : shape) {
        NEMO_CHECK(d >= 0, "tensor shape ", nemo::shape_str(shape), " has a negative dim");
        NEMO_CHECK(d == 0 || n <= INT64_MAX / d, "tensor shape ", nemo::shape_str(shape),
                   " overflows");
        n *= d;
    }
    ndim_ = int(shape.size());
    shape_ = {};
    for (int i = 0; i < ndim_; ++i) shape_[i] = shape[i];
    numel_ = n;
}

Tensor::Tensor(std::span<const int64_t> shape) {
    set_shape(shape);
    storage_ = allocate_floats(numel_);
    std::memset(storage_.get(), 0, size_t(numel_) * sizeof(float));
}

Tensor Tensor::empty(std::span<const int64_t> shape) {
    Tensor t;
    t.set_shape(shape);
    t.storage_ = allocate_floats(t.numel_);
    return t;
}

Tensor Tensor::alias(std::shared_ptr<const void> owner, const float* data,
                     std::span<const int64_t> shape) {
    Tensor t;
    t.set_shape(shape);
    // The aliasing constructor: shares ownership of `owner`, points at `data`.
    t.storage_ = std::shared_ptr<float[]>(std::const_pointer_cast<void>(std::move(owner)),
                                          const_cast<float*>(data));
    return t;
}

Tensor Tensor::from(const std::vector<int64_t>& shape, std::span<const float> values) {
    Tensor t = empty(shape);
    NEMO_CHECK(size_t(t.numel()) == values.size(), "Tensor::from: shape ", t.shape_str(),
               " needs ", t.numel(), " values, got ", values.size());
    std::memcpy(t.data(), values.data(), values.size() * sizeof(float));
    return t;
}

Tensor Tensor::from(std::initializer_list<int64_t> shape, std::span<const float> values) {
    return from(std::vector<int64_t>(shape), values);
}

int64_t Tensor::size(int i) const {
    int j = i < 0 ? i + ndim_ : i;
    NEMO_CHECK(j >= 0 && j < ndim_, "dim ", i, " out of range for tensor of shape ", shape_str());
    return shape_[j];
}

std::string Tensor::shape_str() const { return nemo::shape_str(shape_span()); }

Tensor Tensor::operator[](int64_t i) const {
    NEMO_CHECK(ndim_ >= 1, "cannot index a 0-dim tensor");
    NEMO_CHECK(i >= 0 && i < shape_[0], "index ", i, " out of range for tensor of shape ",
               shape_str());
    Tensor t = *this;
    t.set_shape(shape_span().subspan(1));
    t.offset_ = offset_ + i * t.numel_;
    return t;
}

Tensor Tensor::slice(int64_t begin, int64_t end) const {
    NEMO_CHECK(ndim_ >= 1, "cannot slice a 0-dim tensor");
    NEMO_CHECK(0 <= begin && begin <= end && end <= shape_[0], "slice [", begin, ", ", end,
               ") out of range for tensor of shape ", shape_str());
    const int64_t row = shape_[0] ? numel_ / shape_[0] : 0;
    Tensor t = *this;
    std::array<int64_t, kMaxDims> s = shape_;
    s[0] = end - begin;
    t.set_shape(std::span<const int64_t>(s.data(), size_t(ndim_)));
    t.offset_ = offset_ + begin * row;
    return t;
}

Tensor Tensor::reshape(std::span<const int64_t> shape) const {
    std::vector<int64_t> s(shape.begin(), shape.end());
    int infer = -1;
    int64_t known = 1;
    for (size_t i = 0; i < s.size(); ++i) {
        if (s[i] == -1) {
            NEMO_CHECK(infer < 0, "reshape ", nemo::shape_str(s), ": more than one -1");
            infer = int(i);
        } else {
            known *= s[i];
        }
    }
    if (infer >= 0) {
        NEMO_CHECK(known > 0 && numel_ % known == 0, "cannot reshape ", shape_str(), " to ",
                   nemo::shape_str(s));
        s[infer] = numel_ / known;
    }
    Tensor t = *this;
    t.set_shape(s);
    NEMO_CHECK(t.numel_ == numel_, "cannot reshape ", shape_str(), " to ", nemo::shape_str(s));
    return t;
}

Tensor Tensor::clone() const {
    if (!defined()) return {};
    Tensor t = empty(shape_span());
    std::memcpy(t.data(), data(), size_t(numel_) * sizeof(float));
    return t;
}

Tensor cat0(std::span<const Tensor> parts) {
    NEMO_CHECK(!parts.empty(), "cat0: nothing to concatenate");
    std::vector<int64_t> s = parts[0].shape();
    NEMO_CHECK(!s.empty(), "cat0: cannot concatenate 0-dim tensors");
    int64_t rows = 0;
    for (const Tensor& p : parts) {
        std::vector<int64_t> q = p.shape();
        NEMO_CHECK(q.size() == s.size() && std::equal(q.begin() + 1, q.end(), s.begin() + 1),
                   "cat0: shapes ", parts[0].shape_str(), " and ", p.shape_str(), " differ");
        rows += q[0];
    }
    s[0] = rows;
    Tensor out = Tensor::empty(s);
    float* dst = out.data();
    for (const Tensor& p : parts) {
        std::memcpy(dst, p.data(), size_t(p.numel()) * sizeof(float));
        dst += p.numel();
    }
    return out;
}

}  // namespace nemo
