#include "weights/prepacked.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

#include <nlohmann/json.hpp>

#include "core/error.hpp"
#include "kernels/gemm.hpp"

namespace nemo::weights {

namespace {

using kernels::PackedWeights;
using kernels::Precision;

Precision parse_precision(const std::string& s, const std::string& where) {
    if (s == "f32") return Precision::f32;
    if (s == "bf16") return Precision::bf16;
    if (s == "int8") return Precision::int8;
    fail(where, ": unknown precision \"", printable(s), "\" (f32, bf16 or int8)");
}

// The first value whose exponent is all ones (Inf/NaN) among `panels` (32-bit or bf16
// storage; int8 storage: the value -128): {panel index, flat index}, or {-1, -1}. One pass across the threads in equal
// chunks of all panels together (most panels alone are too small to split evenly), each
// chunk scanned block-wise so the loop vectorises. Panels in `file`'s mapping are read
// through the file (SafeTensorsFile::read_into), a chunk at a time into a buffer of the
// thread's, so that none of their pages enter the process before a product reads them;
// with `file` null they are read in memory.
struct PanelBytes {
    const uint8_t* p;
    size_t bytes;
    DType dtype;
};

// A panel dtype's bits that mark a bad value (all-ones exponent; int8's -128), and its width.
uint32_t bad_bits(DType d) { return d == DType::F32 ? 0x7f800000u : d == DType::BF16 ? 0x7f80u : 0x80u; }

std::pair<int64_t, int64_t> first_non_finite_bits(const std::vector<PanelBytes>& panels,
                                                  const SafeTensorsFile* file) {
    constexpr size_t kChunk = size_t(1) << 16, kBlock = 256;
    std::vector<std::pair<size_t, size_t>> chunks;  // {panel, first element}
    for (size_t i = 0; i < panels.size(); ++i)
        for (size_t b = 0; b < panels[i].bytes / dtype_size(panels[i].dtype); b += kChunk)
            chunks.emplace_back(i, b);
    std::vector<int64_t> bad(chunks.size(), -1);
#pragma omp parallel
    {
        std::vector<uint32_t> buf(file ? kChunk : 0);
#pragma omp for schedule(static)
        for (int64_t c = 0; c < int64_t(chunks.size()); ++c) {
            const PanelBytes& panel = panels[chunks[size_t(c)].first];
            const size_t width = dtype_size(panel.dtype), n = panel.bytes / width;
            const size_t begin = chunks[size_t(c)].second, len = std::min(n, begin + kChunk) - begin;
            const uint8_t* src = panel.p + begin * width;
            if (file) {
                file->read_into({src, len * width}, reinterpret_cast<uint8_t*>(buf.data()));
                src = reinterpret_cast<const uint8_t*>(buf.data());
            }
            const auto* h = reinterpret_cast<const uint16_t*>(src);
            const auto* w = reinterpret_cast<const uint32_t*>(src);
            const uint32_t mask = bad_bits(panel.dtype);
            const auto bits = [&](size_t i) {
                return panel.dtype == DType::F32 ? w[i] : panel.dtype == DType::BF16 ? h[i] : src[i];
            };
            for (size_t b = 0; b < len && bad[size_t(c)] < 0; b += kBlock) {
                const size_t e = std::min(len, b + kBlock);
                uint32_t any = 0;
                if (panel.dtype == DType::BF16)
                    for (size_t i = b; i < e; ++i) any |= uint32_t((h[i] & mask) == mask);
                else if (panel.dtype == DType::F32)
                    for (size_t i = b; i < e; ++i) any |= uint32_t((w[i] & mask) == mask);
                else
                    for (size_t i = b; i < e; ++i) any |= uint32_t(src[i] == mask);
                for (size_t i = b; any && i < e; ++i) {
                    if (panel.dtype == DType::I8 ? bits(i) == mask : (bits(i) & mask) == mask) {
                        bad[size_t(c)] = int64_t(begin + i);
                        break;
                    }
                }
            }
        }
    }
    for (size_t c = 0; c < chunks.size(); ++c)
        if (bad[c] >= 0) return {int64_t(chunks[c].first), bad[c]};
    return {-1, -1};
}

// An integer of the record in [lo, hi]; a float, string or out-of-range number is an error
// (nlohmann's get<int> on 1e10 or 1e20 is undefined behaviour).
int64_t record_int(const nlohmann::json& v, int64_t lo, int64_t hi, const std::string& what) {
    NEMO_CHECK((v.is_number_integer() && (v.is_number_unsigned() ? v.get<uint64_t>() <= uint64_t(hi)
                                                                  : v.get<int64_t>() >= lo && v.get<int64_t>() <= hi)),
               what, " is ", printable(v.dump()), ", expected an integer in [", lo, ", ", hi, "]");
    return v.get<int64_t>();
}

std::vector<int64_t> record_ints(const nlohmann::json& v, const std::string& what) {
    NEMO_CHECK(v.is_array(), what, " is not a list of integers");
    std::vector<int64_t> out;
    for (const auto& x : v) out.push_back(record_int(x, INT64_MIN, INT64_MAX, what + " entry"));
    return out;
}

// Panel dimensions: far above any model's (DINOv2 giant: 6144) and small enough that
// PackedWeights::storage_bytes cannot overflow.
constexpr int64_t kMaxPackedDim = int64_t(1) << 24;

}  // namespace

bool is_prepacked(const SafeTensorsFile& file) { return file.metadata(kPackedKey).has_value(); }

PrepackedSource::PrepackedSource(const SafeTensorsFile& file) : file_(file) {
    const std::string where = file.path() + ": metadata " + kPackedKey;
    const auto text = file.metadata(kPackedKey);
    NEMO_CHECK(text.has_value(), file.path(), ": not a pre-packed file (no metadata ",
               kPackedKey, ")");
    try {
        const auto j = nlohmann::json::parse(*text);
        const int64_t version = record_int(j.at("version"), INT32_MIN, INT32_MAX, where + ": version");
        NEMO_CHECK(version == kPackedVersion, file.path(), ": pre-packed with format version ",
                   version, ", this engine reads version ", kPackedVersion,
                   ": pack the checkpoint again with `nemo pack`");
        const int64_t panel = record_int(j.at("panel"), INT32_MIN, INT32_MAX, where + ": panel");
        NEMO_CHECK(panel == kernels::kPanel, where, ": panel width ", panel, ", this engine's is ",
                   kernels::kPanel);
        precision_ = parse_precision(j.at("precision").get<std::string>(), where);
        identity_ = j.at("identity").get<std::string>();
        NEMO_CHECK(!identity_.empty(), where, ": empty identity");
        for (const auto& [name, v] : j.at("ints").items())
            ints_[name] = record_ints(v, where + ": ints " + printable(name));
        for (const auto& [name, v] : j.at("folded").items())
            folded_[name] = record_ints(v, where + ": folded " + printable(name));
        for (const auto& [name, v] : j.at("weights").items()) {
            NEMO_CHECK(v.is_array() && v.size() == 3, where, ": weights ", printable(name),
                       ": expected [n, k, precision]");
            const std::string what = where + ": weights " + printable(name);
            Weights w{record_int(v[0], 1, kMaxPackedDim, what + " n"), record_int(v[1], 1, kMaxPackedDim, what + " k"),
                      parse_precision(v[2].get<std::string>(), where)};
            weights_[name] = w;
        }
    } catch (const nlohmann::json::exception& e) {
        fail(where, ": ", printable(e.what()));
    }
    for (const auto& [name, shape] : folded_)
        NEMO_CHECK(!file.contains(name), where, ": tensor ", printable(name),
                   " is listed as folded but is in the file");
}

namespace {

size_t panel_bytes(int64_t n, int64_t k, DType d) {
    return d == DType::I8 ? PackedWeights::i8_storage_bytes(n, k)
                          : PackedWeights::storage_bytes(n, k, d == DType::BF16);
}

}  // namespace

std::pair<const uint8_t*, DType> PrepackedSource::panel(const std::string& name) const {
    const auto it = weights_.find(name);
    NEMO_CHECK(it != weights_.end() && file_.contains(name), file_.path(),
               ": pre-packed file lacks the packed weights ", name);
    const Weights& w = it->second;
    const TensorInfo& info = file_.info(name);
    // int8 panels are int8 weights' storage and nothing else's.
    NEMO_CHECK(info.dtype != DType::F16 &&
                   (info.dtype == DType::I8) == (w.precision == kernels::Precision::int8),
               file_.path(), ": packed weights ", name, " (", kernels::precision_name(w.precision),
               ") are stored as ", dtype_name(info.dtype),
               " (F32 or BF16 panels; I8 for int8 weights)");
    const size_t bytes = panel_bytes(w.n, w.k, info.dtype);
    NEMO_CHECK(info.end - info.begin == bytes, file_.path(), ": packed weights ", name, " [", w.n,
               ", ", w.k, "] hold ", info.end - info.begin, " bytes, expected ", bytes);
    return {file_.data_area().data() + info.begin, info.dtype};
}

void PrepackedSource::check_panels(const std::vector<std::string>& names,
                                   const std::vector<const uint8_t*>& data, bool mapped) const {
    std::vector<PanelBytes> panels;
    for (size_t i = 0; i < names.size(); ++i) {
        const Weights& w = weights_.at(names[i]);
        const DType d = file_.info(names[i]).dtype;
        panels.push_back({data[i], panel_bytes(w.n, w.k, d), d});
    }
    const auto [which, at] = first_non_finite_bits(panels, mapped ? &file_ : nullptr);
    NEMO_CHECK(which < 0, file_.path(), ": packed weights ", names[size_t(which)],
               panels[size_t(which)].dtype == DType::I8
                   ? " hold -128 (int8 panels are in [-127, 127]) at flat index "
                   : " hold a non-finite value at flat index ",
               at);
}

// Read through the file: a decode then holds the decoder's panels in its RSS, not the
// encoder's too (and an encode the reverse).
void PrepackedSource::check_mapped_panels() {
    std::vector<std::pair<const uint8_t*, std::string>> mapped;  // in file order
    for (const auto& [name, w] : weights_) {
        const auto [p, dtype] = panel(name);
        if (reinterpret_cast<uintptr_t>(p) % 64 == 0) mapped.emplace_back(p, name);
    }
    std::sort(mapped.begin(), mapped.end());
    std::vector<std::string> names;
    std::vector<const uint8_t*> data;
    for (const auto& [p, name] : mapped) names.push_back(name), data.push_back(p);
    check_panels(names, data, true);
    checked_.insert(names.begin(), names.end());
}

std::vector<int64_t> PrepackedSource::ints(const std::string& name, size_t count) const {
    const auto it = ints_.find(name);
    NEMO_CHECK(it != ints_.end(), file_.path(), ": pre-packed file lacks the integers of ", name);
    NEMO_CHECK(it->second.size() == count, file_.path(), ": ", name, " holds ", it->second.size(),
               " integers, expected ", count);
    return it->second;
}

std::vector<float> PrepackedSource::floats(const std::string& name, int64_t count) const {
    NEMO_CHECK(file_.contains(name), file_.path(), ": pre-packed file lacks tensor ", name);
    const Tensor t = file_.load(name);
    NEMO_CHECK(t.dim() == 1 && (count < 0 || t.numel() == count), file_.path(), ": tensor ",
               name, " has shape ", t.shape_str(), ", expected [", count, "]");
    const int64_t bad = first_non_finite(t.values());
    NEMO_CHECK(bad < 0, file_.path(), ": tensor ", name, " holds a non-finite value at flat index ",
               bad);
    read_.insert(name);
    return {t.data(), t.data() + t.numel()};
}

PackedWeights PrepackedSource::weights(const std::string& name) const {
    const DType dtype = panel(name).second;
    const Weights& w = weights_.at(name);
    const size_t bytes = panel_bytes(w.n, w.k, dtype);
    std::shared_ptr<const uint8_t> data = file_.bytes(name);
    if (!checked_.count(name)) {
        // Not written by `nemo pack` (which aligns every panel): an aligned copy, checked.
        std::shared_ptr<float[]> copy = allocate_floats(int64_t((bytes + 3) / 4));
        std::memcpy(copy.get(), data.get(), bytes);
        data = std::shared_ptr<const uint8_t>(copy, reinterpret_cast<const uint8_t*>(copy.get()));
        check_panels({name}, {data.get()}, false);
    }
    read_.insert(name);
    // The mapping is private and the kernels only read panels: the const goes for the type.
    auto* p = const_cast<uint8_t*>(data.get());
    if (dtype == DType::I8) {
        // Scales and column sums: n floats each beside the panels (sums are integers of
        // magnitude below 2^24, exact in float).
        const std::vector<float> scales = floats(name + "@scale", w.n);
        const std::vector<float> sums = floats(name + "@colsum", w.n);
        std::vector<int32_t> colsums(sums.size());
        for (size_t j = 0; j < sums.size(); ++j) {
            NEMO_CHECK(scales[j] >= 0.0f && sums[j] == std::nearbyint(sums[j]) &&
                           std::fabs(sums[j]) <= 127.0f * float(w.k),
                       file_.path(), ": packed weights ", name, ": column ", j, " has scale ",
                       scales[j], " and sum ", sums[j], " (expected >= 0 and an integer of at most 127 * ",
                       w.k, ")");
            colsums[j] = int32_t(sums[j]);
        }
        return PackedWeights::from_i8_storage(
            w.n, w.k, std::shared_ptr<int8_t[]>(data, reinterpret_cast<int8_t*>(p)), scales, colsums);
    }
    if (dtype == DType::BF16)
        return PackedWeights::from_storage(
            w.n, w.k, w.precision, nullptr,
            std::shared_ptr<uint16_t[]>(data, reinterpret_cast<uint16_t*>(p)));
    return PackedWeights::from_storage(w.n, w.k, w.precision,
                                       std::shared_ptr<float[]>(data, reinterpret_cast<float*>(p)),
                                       nullptr);
}

void PackRecorder::claim(const std::string& name) {
    NEMO_CHECK(names_.insert(name).second, "nemo pack: two packed parts are named ", name);
}

void PackRecorder::ints(const std::string& name, std::vector<int64_t> values) {
    claim(name);
    ints_[name] = std::move(values);
}

void PackRecorder::floats(const std::string& name, std::span<const float> values) {
    claim(name);
    floats_.emplace_back(name, std::vector<float>(values.begin(), values.end()));
}

void PackRecorder::weights(const std::string& name, const PackedWeights& w) {
    claim(name);
    weights_.emplace_back(name, w);
}

void PackRecorder::write(const SafeTensorsFile& source, const std::set<std::string>& kept,
                         Precision precision, const std::string& identity,
                         const std::string& path) const {
    nlohmann::ordered_json record = {{"version", kPackedVersion},
                                     {"panel", kernels::kPanel},
                                     {"precision", kernels::precision_name(precision)},
                                     {"identity", identity},
                                     {"ints", nlohmann::ordered_json::object()},
                                     {"weights", nlohmann::ordered_json::object()},
                                     {"folded", nlohmann::ordered_json::object()}};
    SafeTensorsWriter out;
    out.align_data(64);
    out.evict_after_write();  // so that its loads map huge pages
    // Panels first: each is a multiple of 128 bytes, so all of them start 64-byte aligned.
    for (const auto& [name, w] : weights_) {
        const DType dtype = w.i8_storage() ? DType::I8 : w.bf16_storage() ? DType::BF16 : DType::F32;
        const size_t bytes = w.bytes();
        const uint8_t* p = w.i8_storage()     ? reinterpret_cast<const uint8_t*>(w.data8())
                           : w.bf16_storage() ? reinterpret_cast<const uint8_t*>(w.data16())
                                              : reinterpret_cast<const uint8_t*>(w.data());
        // The recorder's copy of w keeps the storage alive until the write is done.
        std::shared_ptr<const uint8_t> data(std::shared_ptr<const void>(), p);
        out.add_bytes(name, dtype, {int64_t(bytes / dtype_size(dtype))}, data);
        record["weights"][name] = {w.n(), w.k(), kernels::precision_name(w.precision())};
    }
    for (const auto& [name, w] : weights_) {
        if (!w.i8_storage()) continue;
        Tensor scales({w.n()}), sums({w.n()});
        std::copy(w.scales(), w.scales() + w.n(), scales.data());
        std::copy(w.colsums(), w.colsums() + w.n(), sums.data());
        out.add(name + "@scale", scales);
        out.add(name + "@colsum", sums);
    }
    for (const auto& [name, v] : floats_) {
        Tensor t({int64_t(v.size())});
        std::copy(v.begin(), v.end(), t.data());
        out.add(name, t);
    }
    for (const auto& [name, v] : ints_) record["ints"][name] = v;
    for (const std::string& name : source.names()) {
        const TensorInfo& info = source.info(name);
        if (kept.count(name))
            out.add_bytes(name, info.dtype, info.shape, source.bytes(name));
        else
            record["folded"][name] = info.shape;
    }
    for (const auto& [key, value] : source.metadata()) out.set_metadata(key, value);
    out.set_metadata(kPackedKey, record.dump());
    out.write(path);
}

}  // namespace nemo::weights
