#include "weights/safetensors.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <utility>

#include "core/bf16.hpp"
#include "core/error.hpp"
#include "core/image.hpp"

namespace nemo::weights {

// safetensors stores little-endian data; we memcpy it straight into floats.
static_assert(std::endian::native == std::endian::little, "big-endian hosts are not supported");

namespace {

using json = nlohmann::json;

constexpr uint64_t kMaxHeaderBytes = 100ull << 20;

float f16_to_f32(uint16_t h) {
    const uint32_t sign = uint32_t(h >> 15) << 31;
    const uint32_t exp = (h >> 10) & 0x1f;
    const uint32_t mant = h & 0x3ff;
    uint32_t bits;
    if (exp == 0) {
        // Zero or subnormal: mant * 2^-24 is exact in float32.
        const float v = std::ldexp(float(mant), -24);
        return sign ? -v : v;
    } else if (exp == 31) {
        bits = sign | 0x7f800000u | (mant << 13);  // inf, or NaN keeping its payload
    } else {
        bits = sign | ((exp + 127 - 15) << 23) | (mant << 13);
    }
    return std::bit_cast<float>(bits);
}

uint16_t f32_to_f16(float f) {
    const uint32_t x = std::bit_cast<uint32_t>(f);
    const uint16_t sign = uint16_t((x >> 16) & 0x8000);
    const uint32_t a = x & 0x7fffffffu;
    if (a >= 0x7f800000u) {  // inf stays inf; NaN stays a (quiet) NaN
        return a == 0x7f800000u ? uint16_t(sign | 0x7c00) : uint16_t(sign | 0x7e00 | ((a >> 13) & 0x3ff));
    }
    if (a >= 0x477ff000u) return uint16_t(sign | 0x7c00);  // >= 65520 rounds to inf
    if (a < 0x38800000u) {
        // Below the smallest normal half: a multiple of 2^-24, rounded half to even by
        // nearbyint (default rounding mode); 1024 correctly becomes the smallest normal.
        const float scaled = std::bit_cast<float>(a) * 16777216.0f;  // exact: times 2^24
        return uint16_t(sign | uint16_t(std::nearbyint(scaled)));
    }
    uint32_t h = (a >> 13) - ((127u - 15u) << 10);
    const uint32_t rest = a & 0x1fffu;
    if (rest > 0x1000u || (rest == 0x1000u && (h & 1u))) ++h;  // carries into the exponent
    return uint16_t(sign | h);
}

// All 65536 conversions, made once: a lookup beats the branches on model-sized tensors.
const float* f16_table() {
    static const std::vector<float> table = [] {
        std::vector<float> t(65536);
        for (uint32_t h = 0; h < 65536; ++h) t[h] = f16_to_f32(uint16_t(h));
        return t;
    }();
    return table.data();
}

// "nemo-fp1", see SafeTensorsFile::fingerprint(). Lanes make it run at memory speed
// on a model-sized data area; the rotations mix high bits back into low ones.
constexpr uint64_t kP1 = 0x9E3779B185EBCA87ull, kP2 = 0xC2B2AE3D27D4EB4Full;

// The pages wholly inside [p, p + n): what may be dropped or populated without touching
// a neighbouring tensor's bytes.
std::pair<void*, size_t> inner_pages(const void* p, uint64_t n) {
    const auto page = uintptr_t(::sysconf(_SC_PAGESIZE));
    const uintptr_t lo = (uintptr_t(p) + page - 1) / page * page;
    const uintptr_t hi = (uintptr_t(p) + n) / page * page;
    return {reinterpret_cast<void*>(lo), hi > lo ? size_t(hi - lo) : 0};
}

// Drops those pages of a private, never-written file mapping from this process; a later
// read maps them again from the page cache.
void release_pages(const void* p, uint64_t n) {
    const auto [begin, len] = inner_pages(p, n);
    if (len) ::madvise(begin, len, MADV_DONTNEED);
}

// The hash as a stream: whole 32-byte blocks through add_blocks, in order, then finish()
// with the bytes left over; the same value as one pass (hash64).
struct Hash64 {
    uint64_t v[4];
    explicit Hash64(uint64_t seed) : v{seed + kP1, seed + 2 * kP1, seed + 3 * kP1, seed + 4 * kP1} {}
    // n must be a multiple of 32.
    void add_blocks(const uint8_t* p, size_t n) {
        for (; n >= 32; n -= 32, p += 32) {
            for (int i = 0; i < 4; ++i) {
                uint64_t w;
                std::memcpy(&w, p + 8 * i, 8);
                v[i] = std::rotl(v[i] + w * kP2, 31) * kP1;
            }
        }
    }
    uint64_t finish(const uint8_t* tail, size_t n, uint64_t total) const {
        uint64_t h = std::rotl(v[0], 1) + std::rotl(v[1], 7) + std::rotl(v[2], 12) + std::rotl(v[3], 18);
        for (; n > 0; --n, ++tail) h = (h ^ *tail) * kP1;
        h ^= total;
        h ^= h >> 33;
        h *= kP2;
        h ^= h >> 29;
        h *= kP1;
        h ^= h >> 32;
        return h;
    }
};

uint64_t hash64(std::span<const uint8_t> bytes, uint64_t seed) {
    Hash64 s(seed);
    const size_t whole = bytes.size() / 32 * 32;
    s.add_blocks(bytes.data(), whole);
    return s.finish(bytes.data() + whole, bytes.size() - whole, bytes.size());
}

std::string hex16(uint64_t v) {
    char buf[17];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
    return buf;
}

bool parse_dtype(const std::string& s, DType* d) {
    if (s == "F32") *d = DType::F32;
    else if (s == "F16") *d = DType::F16;
    else if (s == "BF16") *d = DType::BF16;
    else if (s == "I8") *d = DType::I8;
    else return false;
    return true;
}

}  // namespace

const char* dtype_name(DType d) {
    switch (d) {
        case DType::F32: return "F32";
        case DType::F16: return "F16";
        case DType::BF16: return "BF16";
        case DType::I8: return "I8";
    }
    return "?";
}

size_t dtype_size(DType d) { return d == DType::F32 ? 4 : d == DType::I8 ? 1 : 2; }

struct SafeTensorsFile::Impl {
    std::string path;
    std::vector<uint8_t> owned;  // from_bytes
    void* map = nullptr;         // open: the whole file, mmap'ed read-only
    int fd = -1;                 // open: the file, kept open for read_into
    size_t map_len = 0;
    const uint8_t* bytes = nullptr;
    uint64_t size = 0;
    uint64_t header_len = 0;
    std::map<std::string, TensorInfo> tensors;
    std::vector<std::string> order;  // by position in the data area
    std::map<std::string, std::string> metadata;
    mutable std::once_flag fingerprint_once;
    mutable std::string fingerprint;

    Impl() = default;
    Impl(const Impl&) = delete;
    Impl& operator=(const Impl&) = delete;
    ~Impl() {
        if (map) ::munmap(map, map_len);
        if (fd >= 0) ::close(fd);
    }

    const uint8_t* data() const { return bytes + 8 + header_len; }
    uint64_t data_size() const { return size - 8 - header_len; }

    void parse();
    void parse_entry(const std::string& name, const json& v);
};

namespace {

// Finds repeated keys at any depth, which JSON parsers silently resolve (nlohmann keeps
// one); a repeated tensor name or field would make the file ambiguous.
struct DuplicateKeys {
    std::vector<std::set<std::string>> open;
    std::string first, entry;  // the first repeated key; the tensor entry it is in
    bool top_level = false;

    bool operator()(int depth, json::parse_event_t ev, json& parsed) {
        if (ev == json::parse_event_t::object_start) {
            open.emplace_back();
        } else if (ev == json::parse_event_t::object_end) {
            open.pop_back();
        } else if (ev == json::parse_event_t::key && first.empty() && !open.empty()) {
            const std::string k = parsed.get<std::string>();
            if (!open.back().insert(k).second) {
                first = k;
                top_level = depth == 1;
            } else if (depth == 1) {
                entry = k;
            }
        }
        return true;
    }
};

}  // namespace

void SafeTensorsFile::Impl::parse() {
    const std::string& P = path;
    NEMO_CHECK(size >= 8, "safetensors file ", P, ": ", size,
               " bytes, too small for the 8-byte header length");
    uint64_t n;
    std::memcpy(&n, bytes, 8);
    NEMO_CHECK(n >= 2, "safetensors file ", P, ": header length ", n, " is too small");
    NEMO_CHECK(n <= kMaxHeaderBytes, "safetensors file ", P, ": header length ", n,
               " exceeds the limit of ", kMaxHeaderBytes, " bytes");
    NEMO_CHECK(n <= size - 8, "safetensors file ", P, ": header length ", n,
               " runs past the end of the file (", size, " bytes)");
    header_len = n;

    json j;
    DuplicateKeys dup;
    try {
        j = json::parse(bytes + 8, bytes + 8 + n, std::ref(dup));
    } catch (const json::exception& e) {
        fail("safetensors file ", P, ": header is not valid JSON (", printable(e.what()), ")");
    }
    if (!dup.first.empty()) {
        if (dup.top_level) fail("safetensors file ", P, ": duplicate tensor name ", printable(dup.first));
        fail("safetensors file ", P, ": entry of tensor ", printable(dup.entry),
             " repeats the key \"", printable(dup.first), "\"");
    }
    NEMO_CHECK(j.is_object(), "safetensors file ", P, ": header is JSON ", j.type_name(),
               ", not an object");

    for (const auto& [name, v] : j.items()) {
        if (name != "__metadata__") {
            parse_entry(name, v);
            continue;
        }
        NEMO_CHECK(v.is_object(), "safetensors file ", P, ": __metadata__ is ", v.type_name(),
                   ", not an object");
        for (const auto& [k, s] : v.items()) {
            NEMO_CHECK(s.is_string(), "safetensors file ", P, ": __metadata__ value of \"", printable(k),
                       "\" is ", s.type_name(), ", not a string");
            metadata[k] = s.get<std::string>();
        }
    }

    // The ranges, sorted, must tile the data area exactly: no overlap, no unexplained bytes.
    std::vector<const TensorInfo*> sorted;
    for (const auto& [name, t] : tensors) sorted.push_back(&t);
    std::sort(sorted.begin(), sorted.end(), [](const TensorInfo* a, const TensorInfo* b) {
        return std::tie(a->begin, a->end, a->name) < std::tie(b->begin, b->end, b->name);
    });
    uint64_t pos = 0;
    const TensorInfo* prev = nullptr;
    for (const TensorInfo* t : sorted) {
        if (t->begin < pos)
            fail("safetensors file ", P, ": tensor ", t->name, " (bytes [", t->begin, ", ",
                 t->end, ")) overlaps tensor ", prev->name, " (bytes [", prev->begin, ", ",
                 prev->end, "))");
        if (t->begin > pos)
            fail("safetensors file ", P, ": bytes [", pos, ", ", t->begin,
                 ") of the data area belong to no tensor (gap before tensor ", t->name, ")");
        pos = t->end;
        prev = t;
        order.push_back(t->name);
    }
    NEMO_CHECK(pos == data_size(), "safetensors file ", P, ": bytes [", pos, ", ", data_size(),
               ") at the end of the data area belong to no tensor");
}

void SafeTensorsFile::Impl::parse_entry(const std::string& name, const json& v) {
    const std::string& P = path;
    const std::string N = printable(name);  // the name as messages show it
    NEMO_CHECK(v.is_object(), "safetensors file ", P, ": entry of tensor ", N, " is ",
               v.type_name(), ", not an object");
    for (const char* key : {"dtype", "shape", "data_offsets"})
        NEMO_CHECK(v.contains(key), "safetensors file ", P, ": tensor ", N, " has no ", key);
    TensorInfo t;
    t.name = name;

    const json& dt = v["dtype"];
    NEMO_CHECK(dt.is_string(), "safetensors file ", P, ": tensor ", N, ": dtype is ",
               dt.type_name(), ", not a string");
    NEMO_CHECK(parse_dtype(dt.get<std::string>(), &t.dtype), "safetensors file ", P,
               ": tensor ", N, " has unsupported dtype ", dt.get<std::string>(),
               " (supported: F32, F16, BF16, I8)");

    const json& sh = v["shape"];
    NEMO_CHECK(sh.is_array(), "safetensors file ", P, ": tensor ", N, ": shape is ",
               sh.type_name(), ", not a list");
    for (const json& d : sh) {
        NEMO_CHECK(d.is_number_unsigned() && d.get<uint64_t>() <= uint64_t(INT64_MAX),
                   "safetensors file ", P, ": tensor ", N, ": shape ", sh.dump(),
                   " has an entry that is not a non-negative integer");
        t.shape.push_back(int64_t(d.get<uint64_t>()));
    }

    const json& off = v["data_offsets"];
    NEMO_CHECK(off.is_array() && off.size() == 2 && off[0].is_number_unsigned() &&
                   off[1].is_number_unsigned(),
               "safetensors file ", P, ": tensor ", N, ": data_offsets ", off.dump(),
               " is not a list [begin, end] of two non-negative integers");
    t.begin = off[0].get<uint64_t>();
    t.end = off[1].get<uint64_t>();
    const std::string what = std::string(dtype_name(t.dtype)) + ", shape " + shape_str(t.shape);
    NEMO_CHECK(t.begin <= t.end, "safetensors file ", P, ": tensor ", N, " (", what,
               "): data_offsets [", t.begin, ", ", t.end, "] end before they begin");
    NEMO_CHECK(t.end <= data_size(), "safetensors file ", P, ": tensor ", N, " (", what,
               "): data_offsets [", t.begin, ", ", t.end, "] run past the end of the data area (",
               data_size(), " bytes)");

    // Element count times dtype size, refusing overflow (a zero dim makes it 0 regardless).
    uint64_t need = dtype_size(t.dtype);
    const bool empty = std::find(t.shape.begin(), t.shape.end(), 0) != t.shape.end();
    for (int64_t d : t.shape) {
        if (empty) break;
        NEMO_CHECK(need <= UINT64_MAX / uint64_t(d), "safetensors file ", P, ": tensor ", N,
                   " (", what, "): the shape's byte size overflows 64 bits");
        need *= uint64_t(d);
    }
    if (empty) need = 0;
    NEMO_CHECK(need == t.end - t.begin, "safetensors file ", P, ": tensor ", N, " (", what,
               "): data_offsets [", t.begin, ", ", t.end, "] hold ", t.end - t.begin,
               " bytes but the shape needs ", need);
    tensors.emplace(name, std::move(t));
}

SafeTensorsFile SafeTensorsFile::open(const std::string& path) {
    auto impl = std::make_shared<Impl>();
    impl->path = path;
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    NEMO_CHECK(fd >= 0, "safetensors file ", path, ": cannot open (", std::strerror(errno), ")");
    struct stat st {};
    if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
        ::close(fd);
        fail("safetensors file ", path, ": not a regular file");
    }
    impl->size = uint64_t(st.st_size);
    if (impl->size >= 8) {  // smaller files fail in parse(); mmap cannot map 0 bytes
        // Writable but private: a tensor aliasing the mapping (view()) can never write the file.
        void* m = ::mmap(nullptr, size_t(impl->size), PROT_READ | PROT_WRITE, MAP_PRIVATE, fd, 0);
        const int err = errno;
        if (m == MAP_FAILED) ::close(fd);
        NEMO_CHECK(m != MAP_FAILED, "safetensors file ", path, ": mmap failed (",
                   std::strerror(err), ")");
        impl->fd = fd;  // for read_into
#ifdef MADV_HUGEPAGE
        // A hint: pages read from disk through this mapping come in 2 MiB folios, which
        // later mappings of the file map as huge pages. Each first touch of a page costs a
        // page-table fill (under a hypervisor's shadow paging, an exit), so a pre-packed
        // file's 4 KiB pages were most of its load time.
        ::madvise(m, size_t(impl->size), MADV_HUGEPAGE);
#endif
        impl->map = m;
        impl->map_len = size_t(impl->size);
        impl->bytes = static_cast<const uint8_t*>(m);
    } else {
        ::close(fd);
    }
    impl->parse();
    SafeTensorsFile f;
    f.impl_ = std::move(impl);
    return f;
}

SafeTensorsFile SafeTensorsFile::from_bytes(std::vector<uint8_t> bytes, const std::string& name) {
    auto impl = std::make_shared<Impl>();
    impl->path = name;
    impl->owned = std::move(bytes);
    impl->bytes = impl->owned.data();
    impl->size = impl->owned.size();
    impl->parse();
    SafeTensorsFile f;
    f.impl_ = std::move(impl);
    return f;
}

const std::string& SafeTensorsFile::path() const { return impl_->path; }

bool SafeTensorsFile::contains(const std::string& name) const {
    return impl_->tensors.count(name) != 0;
}

const TensorInfo& SafeTensorsFile::info(const std::string& name) const {
    auto it = impl_->tensors.find(name);
    NEMO_CHECK(it != impl_->tensors.end(), "safetensors file ", impl_->path, ": no tensor ",
               name);
    return it->second;
}

std::vector<std::string> SafeTensorsFile::names() const { return impl_->order; }

Tensor SafeTensorsFile::load(const std::string& name) const {
    const TensorInfo& t = info(name);
    NEMO_CHECK(t.shape.size() <= size_t(Tensor::kMaxDims), "safetensors file ", impl_->path,
               ": tensor ", name, " has shape ", shape_str(t.shape), ", more than ",
               Tensor::kMaxDims, " dims");
    Tensor out = Tensor::empty(t.shape);
    const uint8_t* src = impl_->data() + t.begin;
    float* dst = out.data();
    const size_t n = size_t(out.numel());
    if (t.end == t.begin) return out;  // nothing stored (a zero dim)
    // The data area need not be aligned: read through memcpy.
    if (t.dtype == DType::F32) {
        std::memcpy(dst, src, n * 4);
    } else if (t.dtype == DType::BF16) {
        for (size_t i = 0; i < n; ++i) {
            uint16_t h;
            std::memcpy(&h, src + 2 * i, 2);
            dst[i] = bf16_to_f32(h);
        }
    } else if (t.dtype == DType::I8) {
        for (size_t i = 0; i < n; ++i) dst[i] = float(int8_t(src[i]));
    } else {
        const float* table = f16_table();
        for (size_t i = 0; i < n; ++i) {
            uint16_t h;
            std::memcpy(&h, src + 2 * i, 2);
            dst[i] = table[h];
        }
    }
    // The copy is what stays: the file's pages need not (a model loads tensor by tensor).
    if (impl_->map) release_pages(src, t.end - t.begin);
    return out;
}

namespace {

// The pages of one tensor's bytes in the mapping, held by the views of it: mapped in one
// call (MADV_POPULATE_READ, not a fault per page) when made, dropped from this process
// (MADV_DONTNEED) when the last view goes. Only pages wholly inside the range are touched,
// so neighbouring tensors are unaffected; the mapping is private and never written, so a
// later read simply maps the page again.
class MappedRange {
public:
    MappedRange(std::shared_ptr<const SafeTensorsFile::Impl> file, const uint8_t* p, uint64_t n)
        : file_(std::move(file)), p_(p), n_(n) {
#ifdef MADV_POPULATE_READ
        const auto [begin, len] = inner_pages(p, n);
        if (len) ::madvise(begin, len, MADV_POPULATE_READ);  // a hint: failure is harmless
#endif
    }
    ~MappedRange() { release_pages(p_, n_); }
    MappedRange(const MappedRange&) = delete;
    MappedRange& operator=(const MappedRange&) = delete;

private:
    std::shared_ptr<const SafeTensorsFile::Impl> file_;  // keeps the mapping alive
    const uint8_t* p_;
    uint64_t n_;
};

void check_shape(const TensorInfo& t, std::span<const int64_t> shape, const std::string& path) {
    bool ok = t.shape.size() == shape.size();
    for (size_t i = 0; ok && i < shape.size(); ++i) ok = shape[i] == -1 || shape[i] == t.shape[i];
    NEMO_CHECK(ok, "safetensors file ", path, ": tensor ", printable(t.name), " has shape ",
               shape_str(t.shape), ", expected ", shape_str(shape));
}

}  // namespace

Tensor SafeTensorsFile::load(const std::string& name, std::span<const int64_t> shape) const {
    check_shape(info(name), shape, impl_->path);
    return load(name);
}

Tensor SafeTensorsFile::view(const std::string& name, std::span<const int64_t> shape) const {
    const TensorInfo& t = info(name);
    check_shape(t, shape, impl_->path);
    const uint8_t* src = impl_->data() + t.begin;
    if (t.dtype != DType::F32 || reinterpret_cast<uintptr_t>(src) % alignof(float) != 0 ||
        t.end == t.begin || t.shape.size() > size_t(Tensor::kMaxDims))
        return load(name);
    const auto* values = reinterpret_cast<const float*>(src);
    if (!impl_->map) return Tensor::alias(impl_, values, t.shape);  // from_bytes: not a mapping
    return Tensor::alias(std::make_shared<const MappedRange>(impl_, src, t.end - t.begin), values,
                         t.shape);
}

std::shared_ptr<const uint8_t> SafeTensorsFile::bytes(const std::string& name) const {
    return {impl_, impl_->data() + info(name).begin};
}

void SafeTensorsFile::read_into(std::span<const uint8_t> bytes, uint8_t* dst) const {
    const std::span<const uint8_t> area = data_area();
    NEMO_CHECK(bytes.data() >= area.data() && bytes.data() + bytes.size() <= area.data() + area.size(),
               "safetensors file ", impl_->path, ": read of bytes outside its data area");
    if (impl_->fd < 0) {
        std::memcpy(dst, bytes.data(), bytes.size());
        return;
    }
    uint64_t at = uint64_t(bytes.data() - impl_->bytes);
    for (size_t left = bytes.size(); left > 0;) {
        const ssize_t n = ::pread(impl_->fd, dst, left, off_t(at));
        if (n < 0 && errno == EINTR) continue;
        NEMO_CHECK(n > 0, "safetensors file ", impl_->path, ": read failed at byte ", at, " (",
                   n < 0 ? std::strerror(errno) : "file shorter than its mapping", ")");
        dst += n, at += uint64_t(n), left -= size_t(n);
    }
}

const std::map<std::string, std::string>& SafeTensorsFile::metadata() const {
    return impl_->metadata;
}

std::optional<std::string> SafeTensorsFile::metadata(const std::string& key) const {
    auto it = impl_->metadata.find(key);
    if (it == impl_->metadata.end()) return std::nullopt;
    return it->second;
}

std::span<const uint8_t> SafeTensorsFile::data_area() const {
    return {impl_->data(), size_t(impl_->data_size())};
}

std::string SafeTensorsFile::fingerprint() const {
    std::call_once(impl_->fingerprint_once, [&] {
        const uint64_t h = hash64(header_bytes(), 0);
        // In chunks, each chunk's pages dropped from this process once hashed (they stay
        // in the page cache), so hashing a mapped file never holds all of it.
        const std::span<const uint8_t> area = data_area();
        constexpr size_t kChunk = size_t(64) << 20;  // a multiple of 32 and of the page
        Hash64 s(h);
        const size_t whole = area.size() / 32 * 32;
        for (size_t off = 0; off < whole; off += kChunk) {
            const size_t n = std::min(kChunk, whole - off);
            s.add_blocks(area.data() + off, n);
            if (impl_->map) release_pages(area.data() + off, n);
        }
        impl_->fingerprint = hex16(s.finish(area.data() + whole, area.size() - whole, area.size()));
    });
    return impl_->fingerprint;
}

std::span<const uint8_t> SafeTensorsFile::header_bytes() const {
    return {impl_->bytes + 8, size_t(impl_->header_len)};
}

std::string digest_hex(std::span<const uint8_t> bytes) { return hex16(hash64(bytes, 0)); }

void SafeTensorsWriter::add(const std::string& name, const Tensor& t, DType dtype) {
    NEMO_CHECK(t.defined(), "SafeTensorsWriter: tensor ", name, " is undefined");
    NEMO_CHECK(name != "__metadata__", "SafeTensorsWriter: __metadata__ is not a tensor name");
    NEMO_CHECK(dtype != DType::I8, "SafeTensorsWriter: tensor ", name,
               ": I8 is written from bytes (add_bytes) only");
    for (const Entry& e : entries_)
        NEMO_CHECK(e.name != name, "SafeTensorsWriter: duplicate tensor name ", name);
    entries_.push_back({name, t, dtype, {}, {}});
}

void SafeTensorsWriter::add_bytes(const std::string& name, DType dtype,
                                  std::vector<int64_t> shape, std::shared_ptr<const uint8_t> data) {
    NEMO_CHECK(name != "__metadata__", "SafeTensorsWriter: __metadata__ is not a tensor name");
    for (const Entry& e : entries_)
        NEMO_CHECK(e.name != name, "SafeTensorsWriter: duplicate tensor name ", name);
    int64_t n = 1;
    for (int64_t d : shape) {
        NEMO_CHECK(d >= 0, "SafeTensorsWriter: tensor ", name, " has a negative size");
        n *= d;
    }
    NEMO_CHECK(data || n == 0, "SafeTensorsWriter: tensor ", name, " has no data");
    entries_.push_back({name, Tensor(), dtype, std::move(shape), std::move(data)});
}

void SafeTensorsWriter::align_data(size_t bytes) {
    NEMO_CHECK(bytes >= 8 && bytes % 8 == 0, "SafeTensorsWriter: alignment ", bytes,
               " is not a multiple of 8");
    align_ = bytes;
}

uint64_t SafeTensorsWriter::Entry::bytes() const {
    if (!raw && tensor.defined()) return uint64_t(tensor.numel()) * dtype_size(dtype);
    uint64_t n = 1;
    for (int64_t d : shape) n *= uint64_t(d);
    return n * dtype_size(dtype);
}

void SafeTensorsWriter::set_metadata(const std::string& key, const std::string& value) {
    metadata_[key] = value;
}

void SafeTensorsWriter::write(const std::string& path) const {
    nlohmann::ordered_json header = nlohmann::ordered_json::object();
    if (!metadata_.empty()) header["__metadata__"] = metadata_;
    uint64_t offset = 0;
    for (const Entry& e : entries_) {
        const uint64_t bytes = e.bytes();
        header[e.name] = {{"dtype", dtype_name(e.dtype)},
                          {"shape", e.raw ? e.shape : e.tensor.shape()},
                          {"data_offsets", {offset, offset + bytes}}};
        offset += bytes;
    }
    std::string text;
    try {
        text = header.dump();
    } catch (const nlohmann::json::exception& e) {
        fail("cannot write ", path, ": a tensor name or metadata string is not UTF-8 (",
             printable(e.what()), ")");
    }
    // The data area starts at a multiple of align_ (8 + the header's length).
    text.append((align_ - (8 + text.size()) % align_) % align_, ' ');
    const uint64_t len = text.size();

    AtomicFile file(path);
    if (evict_) file.evict_on_commit();
    file.write(&len, 8);
    file.write(text.data(), text.size());
    std::vector<uint16_t> buf;
    for (const Entry& e : entries_) {
        if (e.raw || !e.tensor.defined()) {
            if (e.bytes()) file.write(e.raw.get(), e.bytes());
            continue;
        }
        const std::span<const float> v = e.tensor.values();
        if (e.dtype == DType::F32) {
            file.write(v.data(), v.size_bytes());
            continue;
        }
        constexpr size_t kChunk = 1 << 16;  // bounded extra memory for any tensor size
        for (size_t i = 0; i < v.size(); i += kChunk) {
            const size_t m = std::min(kChunk, v.size() - i);
            buf.resize(m);
            for (size_t k = 0; k < m; ++k)
                buf[k] = e.dtype == DType::BF16 ? f32_to_bf16(v[i + k]) : f32_to_f16(v[i + k]);
            file.write(buf.data(), m * 2);
        }
    }
    file.commit();
}

}  // namespace nemo::weights
