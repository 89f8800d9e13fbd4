// Pre-packed weights files (weights/prepacked.hpp, `nemo pack`): a packed copy loads to the
// same model bit for bit, with every panel mapped 64-byte aligned; damaged or mismatched
// copies are refused with the file and the part named.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <optional>
#include <nlohmann/json.hpp>
#include <string>
#include <unistd.h>
#include <vector>

#include "../golden/golden_compare.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "weights/pack_cache.hpp"
#include "weights/prepacked.hpp"
#include "weights/safetensors.hpp"

namespace fs = std::filesystem;
using nemo::kernels::Precision;
using nemo::weights::SafeTensorsFile;

namespace {

struct TmpDir {
    fs::path dir = fs::path(NEMO_BUILD_DIR) / ("test_prepacked." + std::to_string(::getpid()));
    TmpDir() { fs::create_directories(dir); }
    ~TmpDir() { fs::remove_all(dir); }
    std::string operator/(const std::string& name) const { return (dir / name).string(); }
};

std::vector<uint8_t> read_bytes(const std::string& path) {
    std::ifstream f(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(f), {}};
}

void write_bytes(const std::string& path, const std::vector<uint8_t>& b) {
    std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(b.data()),
                                                std::streamsize(b.size()));
}

// A copy of a safetensors file with its header edited (tensor offsets are relative to the
// data area, so the data stays as it is).
void edit_header(const std::string& in, const std::string& out,
                 const std::function<void(nlohmann::json&)>& edit) {
    const std::vector<uint8_t> b = read_bytes(in);
    uint64_t n;
    std::memcpy(&n, b.data(), 8);
    nlohmann::json h = nlohmann::json::parse(b.begin() + 8, b.begin() + 8 + int64_t(n));
    edit(h);
    const std::string text = h.dump();
    const uint64_t len = text.size();
    std::vector<uint8_t> o(8);
    std::memcpy(o.data(), &len, 8);
    o.insert(o.end(), text.begin(), text.end());
    o.insert(o.end(), b.begin() + 8 + int64_t(n), b.end());
    write_bytes(out, o);
}

// The record as JSON, edited and put back.
void edit_record(const std::string& in, const std::string& out,
                 const std::function<void(nlohmann::json&)>& edit) {
    edit_header(in, out, [&](nlohmann::json& h) {
        auto record = nlohmann::json::parse(h["__metadata__"]["nemo_packed"].get<std::string>());
        edit(record);
        h["__metadata__"]["nemo_packed"] = record.dump();
    });
}

std::string load_error(const std::string& path, Precision p = Precision::f32) {
    try {
        nemo::Model::load(path, {p});
    } catch (const nemo::Error& e) {
        return e.what();
    }
    return "(no error)";
}

void check_same(const nemo::Tensor& a, const nemo::Tensor& b, const std::string& what) {
    INFO(what);
    REQUIRE(a.numel() == b.numel());
    CHECK(std::memcmp(a.data(), b.data(), size_t(a.numel()) * 4) == 0);
}

// encode and decode with both models give the same bytes.
void check_models_agree(const std::string& name, const nemo::Model& a, const nemo::Model& b) {
    const auto inputs = golden::open(name, "inputs.safetensors");
    const auto templates = golden::images_of(inputs.load("template_images"));
    const auto queries = golden::images_of(inputs.load("query_images"));
    const nemo::NemoObject oa = a.encode(templates, inputs.load("sample_points"));
    const nemo::NemoObject ob = b.encode(templates, inputs.load("sample_points"));
    check_same(oa.surface_points, ob.surface_points, name + " surface_points");
    check_same(oa.features_3d_updated, ob.features_3d_updated, name + " features_3d_updated");
    check_same(oa.gradients, ob.gradients, name + " gradients");
    CHECK(oa.model_fingerprint == ob.model_fingerprint);
    const nemo::DecodedMaps ma = a.decode(oa, queries), mb = b.decode(oa, queries);
    for (const char* m : golden::kMaps)
        check_same(golden::map_of(ma, m), golden::map_of(mb, m), name + " " + m);
}

}  // namespace

TEST_CASE("prepacked: a packed copy encodes and decodes bit for bit as its source",
          "[prepacked]") {
    TmpDir tmp;
    for (const char* name : golden::kModels)
        for (const Precision p : {Precision::f32, Precision::bf16}) {
            const std::string src = golden::model_file(name, "model.safetensors");
            const std::string packed = tmp / (std::string(name) + ".packed.safetensors");
            INFO(name << " " << nemo::kernels::precision_name(p));
            nemo::Model::pack(src, packed, {p});
            const nemo::Model a = nemo::Model::load(src, {p});
            const nemo::Model b = nemo::Model::load(packed, {p});
            CHECK(b.identity() == a.identity());
            CHECK(b.precision() == p);
            check_models_agree(name, a, b);
        }
}

TEST_CASE("prepacked: panels are 64-byte aligned views of the mapping", "[prepacked]") {
    TmpDir tmp;
    const std::string packed = tmp / "p.safetensors";
    nemo::Model::pack(golden::model_file("prenorm_bnout", "model.safetensors"), packed);
    const SafeTensorsFile f = SafeTensorsFile::open(packed);
    REQUIRE(nemo::weights::is_prepacked(f));
    const auto record = nlohmann::json::parse(*f.metadata("nemo_packed"));
    int panels = 0;
    for (const auto& [name, v] : record["weights"].items()) {
        INFO(name);
        CHECK(reinterpret_cast<uintptr_t>(f.bytes(name).get()) % 64 == 0);
        ++panels;
    }
    CHECK(panels > 20);
    // The folded tensors are gone from the file, and the kept ones are unchanged.
    const SafeTensorsFile src = SafeTensorsFile::open(golden::model_file("prenorm_bnout", "model.safetensors"));
    for (const auto& [name, shape] : record["folded"].items()) {
        CHECK_FALSE(f.contains(name));
        CHECK(src.info(name).shape == shape.get<std::vector<int64_t>>());
    }
    CHECK(f.contains("backbone.pos_embed"));
    CHECK_FALSE(f.contains("backbone.blocks.0.mlp.fc1.weight"));
    CHECK(f.load("backbone.pos_embed").values().size() == src.load("backbone.pos_embed").values().size());
}

TEST_CASE("prepacked: damaged or mismatched copies are refused by name", "[prepacked]") {
    TmpDir tmp;
    const std::string src = golden::model_file("postnorm_posenc", "model.safetensors");
    const std::string packed = tmp / "p.safetensors";
    nemo::Model::pack(src, packed);
    const SafeTensorsFile f = SafeTensorsFile::open(packed);
    const auto record = nlohmann::json::parse(*f.metadata("nemo_packed"));
    const std::string some = record["weights"].begin().key();

    SECTION("a NaN in a panel") {
        std::vector<uint8_t> b = read_bytes(packed);
        uint64_t header;
        std::memcpy(&header, b.data(), 8);
        const auto& info = f.info(some);
        const size_t off = 8 + header + info.begin + 4 * 5;  // the data area follows the header
        const float nan = std::numeric_limits<float>::quiet_NaN();
        if (info.dtype == nemo::weights::DType::F32) std::memcpy(&b[off], &nan, 4);
        else b[off] = 0xc0, b[off + 1] = 0x7f;  // bf16 NaN, little-endian
        const std::string bad = tmp / "nan.safetensors";
        write_bytes(bad, b);
        const std::string msg = load_error(bad);
        CHECK(msg.find(bad) != std::string::npos);
        CHECK(msg.find(some) != std::string::npos);
        CHECK(msg.find("non-finite") != std::string::npos);
    }
    SECTION("a NaN in the last panel, mapped or copied") {
        // The mapped panels are checked in one pass over all of them, a panel that is not
        // 64-byte aligned (a file not written by `nemo pack`) when it is copied.
        std::string last;
        uint64_t end = 0;
        for (const auto& [name, v] : record["weights"].items())
            if (f.info(name).end > end) end = f.info(name).end, last = name;
        REQUIRE(last != some);
        std::vector<uint8_t> b = read_bytes(packed);
        uint64_t header;
        std::memcpy(&header, b.data(), 8);
        const auto& info = f.info(last);
        const size_t off = 8 + header + info.end - 4;  // its last value (an f32's high half)
        b[off + 2] = 0xc0, b[off + 3] = 0x7f;           // a NaN in either storage
        const std::string bad = tmp / "nan-last.safetensors";
        write_bytes(bad, b);
        const std::string unaligned = tmp / "nan-last-unaligned.safetensors";
        edit_header(bad, unaligned, [](nlohmann::json& h) { h["__metadata__"]["pad"] = "x"; });
        REQUIRE(reinterpret_cast<uintptr_t>(SafeTensorsFile::open(unaligned).bytes(last).get()) % 64 != 0);
        for (const std::string& file : {bad, unaligned}) {
            const std::string msg = load_error(file);
            INFO(msg);
            CHECK(msg.find(file) != std::string::npos);
            CHECK(msg.find("packed weights " + last + " hold a non-finite value") != std::string::npos);
        }
    }
    SECTION("another format version") {
        const std::string bad = tmp / "v.safetensors";
        edit_record(packed, bad, [](nlohmann::json& r) { r["version"] = 99; });
        const std::string msg = load_error(bad);
        CHECK(msg.find("format version 99") != std::string::npos);
        CHECK(msg.find("nemo pack") != std::string::npos);
    }
    SECTION("another precision") {
        const std::string msg = load_error(packed, Precision::bf16);
        CHECK(msg.find("pre-packed for precision f32, loaded with bf16") != std::string::npos);
    }
    SECTION("numbers that are not integers, or a panel size that overflows") {
        // Fuzzer findings: get<int> on JSON floats was undefined behaviour; [32, 2^61] wrapped
        // storage_bytes to a 0-byte panel that passed the size check.
        const std::pair<std::function<void(nlohmann::json&)>, std::string> cases[] = {
            {[](nlohmann::json& r) { r["version"] = 1e10; }, "version is 10000000000.0, expected an integer"},
            {[](nlohmann::json& r) { r["ints"]["a"] = {1e20}; }, "ints a entry is 1e+20, expected an integer"},
            {[&](nlohmann::json& r) { r["weights"][some][1] = 1e20; }, " k is 1e+20, expected an integer in [1, 16777216]"},
            {[&](nlohmann::json& r) { r["weights"][some] = {32, int64_t(1) << 61, "f32"}; },
             " k is 2305843009213693952, expected an integer in [1, 16777216]"}};
        for (const auto& [edit, what] : cases) {
            const std::string bad = tmp / "int.safetensors";
            edit_record(packed, bad, edit);
            const std::string msg = load_error(bad);
            INFO(msg);
            CHECK(msg.find(bad) != std::string::npos);
            CHECK(msg.find(what) != std::string::npos);
        }
    }
    SECTION("panels of the wrong size") {
        const std::string bad = tmp / "size.safetensors";
        edit_record(packed, bad, [&](nlohmann::json& r) { r["weights"][some][1] = 3; });
        const std::string msg = load_error(bad);
        CHECK(msg.find(some) != std::string::npos);
        CHECK(msg.find("bytes, expected") != std::string::npos);
    }
    SECTION("a missing part") {
        const std::string bad = tmp / "missing.safetensors";
        edit_record(packed, bad, [&](nlohmann::json& r) { r["weights"].erase(some); });
        const std::string msg = load_error(bad);
        CHECK(msg.find("lacks the packed weights " + some) != std::string::npos);
    }
    SECTION("bad operator dimensions") {
        const std::string bad = tmp / "dims.safetensors";
        std::string key;
        edit_record(packed, bad, [&](nlohmann::json& r) {
            key = r["ints"].begin().key();
            r["ints"][key][0] = -4;
        });
        const std::string msg = load_error(bad);
        CHECK(msg.find(key.substr(0, key.find('@'))) != std::string::npos);
        CHECK(msg.find("bad dimensions") != std::string::npos);
    }
    SECTION("a record that is not JSON") {
        const std::string bad = tmp / "json.safetensors";
        edit_header(packed, bad, [](nlohmann::json& h) { h["__metadata__"]["nemo_packed"] = "{"; });
        const std::string msg = load_error(bad);
        CHECK(msg.find(bad + ": metadata nemo_packed") != std::string::npos);
    }
    SECTION("packing a packed file") {
        try {
            nemo::Model::pack(packed, tmp / "again.safetensors");
            FAIL("packing a pre-packed file did not throw");
        } catch (const nemo::Error& e) {
            CHECK(std::string(e.what()).find("pre-packed already") != std::string::npos);
        }
        CHECK_FALSE(fs::exists(tmp / "again.safetensors"));
    }
}

// The packing cache (weights/pack_cache.hpp): the first load of a plain file writes its
// packed copy, later loads map it, and a copy that cannot be used or written costs a
// repack or a plain load, never an error.
TEST_CASE("prepacked: damaged int8 copies are refused by name", "[prepacked][int8]") {
    TmpDir tmp;
    const std::string src = golden::model_file("postnorm_posenc", "model.safetensors");
    const std::string packed = tmp / "p8.safetensors";
    nemo::Model::pack(src, packed, {Precision::int8});
    const SafeTensorsFile f = SafeTensorsFile::open(packed);
    const auto record = nlohmann::json::parse(*f.metadata("nemo_packed"));
    std::string some;  // an int8 panel
    for (const auto& [name, v] : record["weights"].items())
        if (v[2] == "int8") some = name;
    REQUIRE(!some.empty());
    REQUIRE(f.info(some).dtype == nemo::weights::DType::I8);
    // The file with byte `at` of tensor `name`'s data replaced by the bytes of `value`.
    const auto with = [&](const std::string& name, size_t at, const void* value, size_t n) {
        std::vector<uint8_t> b = read_bytes(packed);
        uint64_t header;
        std::memcpy(&header, b.data(), 8);
        std::memcpy(&b[8 + header + f.info(name).begin + at], value, n);
        const std::string bad = tmp / ("bad-" + std::to_string(at) + ".safetensors");
        write_bytes(bad, b);
        return bad;
    };
    const auto refused = [&](const std::string& bad, const std::string& what) {
        const std::string msg = load_error(bad, Precision::int8);
        INFO(msg);
        CHECK(msg.find(bad) != std::string::npos);
        CHECK(msg.find(some) != std::string::npos);
        CHECK(msg.find(what) != std::string::npos);
    };
    REQUIRE(load_error(packed, Precision::int8) == "(no error)");
    SECTION("-128 in a panel, outside the symmetric range") {
        const int8_t v = -128;
        refused(with(some, 5, &v, 1), "hold -128");
    }
    SECTION("a negative scale or a column sum that is not an integer") {
        const float negative = -1.0f, fraction = 0.5f;
        refused(with(some + "@scale", 0, &negative, 4), "column 0 has scale -1");
        refused(with(some + "@colsum", 4, &fraction, 4), "column 1 has scale");
    }
    SECTION("an int8 panel recorded as f32 weights") {
        const std::string bad = tmp / "i8-as-f32.safetensors";
        edit_record(packed, bad, [&](nlohmann::json& r) { r["weights"][some][2] = "f32"; });
        refused(bad, "stored as I8");
    }
}

TEST_CASE("pack cache: packed once, then mapped, the same numbers", "[prepacked][cache]") {
    TmpDir tmp;
    const std::string name = "postnorm_posenc", src = golden::model_file(name, "model.safetensors");
    const std::string dir = tmp / "cache";
    const nemo::LoadOptions cached{.cache_dir = dir};
    const std::string file = nemo::weights::cache_file(
        dir, SafeTensorsFile::open(src), nemo::Model::load(src, {.cache = false}).identity(),
        Precision::f32);
    REQUIRE_FALSE(fs::exists(file));
    const nemo::Model first = nemo::Model::load(src, cached);  // a miss: packs and writes
    REQUIRE(fs::exists(file));
    CHECK(nemo::weights::is_prepacked(SafeTensorsFile::open(file)));
    const auto written = fs::last_write_time(file);
    const nemo::Model second = nemo::Model::load(src, cached);  // a hit: maps the copy
    CHECK(fs::last_write_time(file) == written);
    CHECK(second.path() == src);
    CHECK(second.identity() == first.identity());
    check_models_agree(name, nemo::Model::load(src, {.cache = false}), second);

    // Each precision has its copy (a bf16 copy's numbers: the first test case).
    const nemo::Model b = nemo::Model::load(src, {.precision = Precision::bf16, .cache_dir = dir});
    CHECK(b.precision() == Precision::bf16);
    CHECK(std::distance(fs::directory_iterator(dir), fs::directory_iterator()) == 2);
    CHECK(nemo::Model::load(src, {.precision = Precision::bf16, .cache_dir = dir}).precision() ==
          Precision::bf16);
    CHECK(std::distance(fs::directory_iterator(dir), fs::directory_iterator()) == 2);
    // A pre-packed file is loaded as it is, not cached again.
    const std::string packed = tmp / "p.safetensors";
    nemo::Model::pack(src, packed);
    nemo::Model::load(packed, cached);
    CHECK(std::distance(fs::directory_iterator(dir), fs::directory_iterator()) == 2);
}

TEST_CASE("pack cache: a stale, damaged or unwritable copy", "[prepacked][cache]") {
    TmpDir tmp;
    const std::string name = "prenorm_bnout", src = golden::model_file(name, "model.safetensors");
    const std::string dir = tmp / "cache";
    const nemo::LoadOptions cached{.cache_dir = dir};
    const nemo::Model plain = nemo::Model::load(src, {.cache = false});
    const std::string file =
        nemo::weights::cache_file(dir, SafeTensorsFile::open(src), plain.identity(), Precision::f32);
    nemo::Model::load(src, cached);
    const std::vector<uint8_t> good = read_bytes(file);
    // Each damage is repacked in place: the load succeeds and leaves the whole copy again
    // (whose numbers the test above checks).
    const auto repacked = [&](const char* what) {
        INFO(what);
        CHECK(nemo::Model::load(src, cached).identity() == plain.identity());
        CHECK(read_bytes(file) == good);
    };
    SECTION("an older packing version") {
        edit_record(file, file + ".old", [](nlohmann::json& r) { r["version"] = 1; });
        fs::rename(file + ".old", file);
        repacked("version 1");
    }
    SECTION("truncated") {
        write_bytes(file, {good.begin(), good.begin() + int64_t(good.size() / 2)});
        repacked("half the file");
    }
    SECTION("not a safetensors file, or empty") {
        write_bytes(file, std::vector<uint8_t>(100, 'x'));
        repacked("garbage");
        write_bytes(file, {});
        repacked("empty");
    }
    SECTION("the packing of another model under its name") {
        nemo::Model::pack(golden::model_file("postnorm_posenc", "model.safetensors"), file);
        repacked("another model");
    }
    SECTION("a directory that cannot be made: a plain load, nothing written") {
        write_bytes(tmp / "blocker", {});
        const nemo::LoadOptions blocked{.cache_dir = tmp / "blocker/cache"};
        CHECK(nemo::Model::load(src, blocked).identity() == plain.identity());
        CHECK(fs::is_regular_file(tmp / "blocker"));
    }
    SECTION("off: nothing read or written") {
        fs::remove(file);
        nemo::Model::load(src, {.cache = false});
        nemo::Model::load(src, {.cache_dir = "off"});
        CHECK_FALSE(fs::exists(file));
    }
}

TEST_CASE("pack cache: its directory and its file names", "[prepacked][cache]") {
    using nemo::weights::cache_directory;
    // Restores the variables this test changes.
    struct Env {
        std::vector<std::pair<std::string, std::optional<std::string>>> saved;
        void set(const char* k, const char* v) {
            const char* old = std::getenv(k);
            saved.emplace_back(k, old ? std::optional<std::string>(old) : std::nullopt);
            v ? ::setenv(k, v, 1) : ::unsetenv(k);
        }
        ~Env() {
            for (auto it = saved.rbegin(); it != saved.rend(); ++it)
                it->second ? ::setenv(it->first.c_str(), it->second->c_str(), 1)
                           : ::unsetenv(it->first.c_str());
        }
    } env;
    env.set("NEMO_CACHE_DIR", nullptr);
    env.set("XDG_CACHE_HOME", nullptr);
    env.set("HOME", "/home/u");
    CHECK(cache_directory("") == "/home/u/.cache/nemo-cpp");
    env.set("XDG_CACHE_HOME", "/x");
    CHECK(cache_directory("") == "/x/nemo-cpp");
    env.set("NEMO_CACHE_DIR", "/n");
    CHECK(cache_directory("") == "/n");
    CHECK(cache_directory("/given") == "/given");
    env.set("NEMO_CACHE_DIR", "off");
    CHECK(cache_directory("") == "");
    CHECK(cache_directory("/given") == "/given");  // an explicit directory wins
    CHECK(cache_directory("off") == "");
    env.set("NEMO_CACHE_DIR", nullptr);
    env.set("XDG_CACHE_HOME", nullptr);
    env.set("HOME", nullptr);
    CHECK(cache_directory("") == "");

    // The key: identity, header (dtypes: the F32 and BF16 files of one checkpoint share
    // the identity) and precision each change the name.
    const SafeTensorsFile a = SafeTensorsFile::open(golden::model_file("postnorm_posenc", "model.safetensors"));
    const SafeTensorsFile b = SafeTensorsFile::open(golden::model_file("prenorm_bnout", "model.safetensors"));
    const std::string base = nemo::weights::cache_file("/c", a, "checkpoint:00", Precision::f32);
    CHECK(base.rfind("/c/", 0) == 0);
    CHECK(base.size() == std::string("/c/").size() + 16 + std::string(".f32.safetensors").size());
    CHECK(nemo::weights::cache_file("/c", a, "checkpoint:00", Precision::f32) == base);
    CHECK(nemo::weights::cache_file("/c", a, "checkpoint:01", Precision::f32) != base);
    CHECK(nemo::weights::cache_file("/c", b, "checkpoint:00", Precision::f32) != base);
    const std::string b16 = nemo::weights::cache_file("/c", a, "checkpoint:00", Precision::bf16);
    CHECK(b16.substr(3, 16) != base.substr(3, 16));
    CHECK(b16.substr(19) == ".bf16.safetensors");
}
