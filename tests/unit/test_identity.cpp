// The model identity (weights/identity.hpp): files of one checkpoint in different dtypes
// share a checkpoint_id, so a NeMO encoded with one decodes with the other without force;
// files without one keep the file fingerprint; a malformed checkpoint_id is refused.
#include <catch2/catch.hpp>

#include <filesystem>
#include <optional>
#include <string>
#include <unistd.h>
#include <vector>

#include "core/error.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "weights/identity.hpp"
#include "weights/safetensors.hpp"

namespace fs = std::filesystem;
using nemo::weights::DType;
using nemo::weights::SafeTensorsFile;

namespace {

const std::string kGolden = std::string(NEMO_TESTS_DIR) + "/golden/prenorm_bnout/";
const std::string kId = "0123456789abcdef0123456789abcdef";

struct TmpDir {
    fs::path dir = fs::path(NEMO_BUILD_DIR) / ("test_identity." + std::to_string(::getpid()));
    TmpDir() { fs::create_directories(dir); }
    ~TmpDir() { fs::remove_all(dir); }
};

// The golden model's tensors written as `dtype`, its metadata plus checkpoint_id = `id`.
std::string copy_model(const fs::path& dir, const std::string& name, DType dtype,
                       std::optional<std::string> id) {
    const auto src = SafeTensorsFile::open(kGolden + "model.safetensors");
    nemo::weights::SafeTensorsWriter w;
    for (const auto& n : src.names()) w.add(n, src.load(n), dtype);
    for (const auto& [k, v] : src.metadata()) w.set_metadata(k, v);
    if (id) w.set_metadata("checkpoint_id", *id);
    const std::string path = (dir / name).string();
    w.write(path);
    return path;
}

std::string load_error(const std::string& path) {
    try {
        nemo::Model::load(path);
    } catch (const nemo::Error& e) {
        return e.what();
    }
    return "";
}

std::vector<nemo::Tensor> images(const SafeTensorsFile& f, const char* name) {
    const nemo::Tensor all = f.load(name);
    std::vector<nemo::Tensor> out;
    for (int64_t i = 0; i < all.size(0); ++i) out.push_back(all[i]);
    return out;
}

}  // namespace

TEST_CASE("identity: one checkpoint in f32 and bf16 shares its checkpoint id", "[identity]") {
    TmpDir tmp;
    const nemo::Model f32 = nemo::Model::load(copy_model(tmp.dir, "f32.safetensors", DType::F32, kId));
    const nemo::Model bf16 = nemo::Model::load(copy_model(tmp.dir, "bf16.safetensors", DType::BF16, kId));
    CHECK(f32.identity() == "checkpoint:" + kId);
    CHECK(bf16.identity() == f32.identity());

    const auto inputs = SafeTensorsFile::open(kGolden + "inputs.safetensors");
    const nemo::Tensor points = inputs.load("sample_points").slice(0, 16);
    const nemo::NemoObject obj = f32.encode(images(inputs, "template_images"), points);
    CHECK(obj.model_fingerprint == "checkpoint:" + kId);
    const auto queries = images(inputs, "query_images");
    CHECK_NOTHROW(bf16.decode(obj, queries));  // no force needed
    CHECK_NOTHROW(bf16.transform(obj, nemo::Similarity{}));
    const nemo::NemoObject both[] = {obj, obj};
    CHECK_NOTHROW(bf16.concat(both));

    // Another checkpoint is refused, naming both identities and the file.
    const std::string other_id = "fedcba9876543210fedcba9876543210";
    const std::string other_path = copy_model(tmp.dir, "other.safetensors", DType::F32, other_id);
    const nemo::Model other = nemo::Model::load(other_path);
    try {
        other.decode(obj, queries);
        FAIL("decoding a NeMO of another checkpoint did not throw");
    } catch (const nemo::Error& e) {
        const std::string msg = e.what();
        INFO(msg);
        CHECK(msg.find("checkpoint id " + kId) != std::string::npos);
        CHECK(msg.find("checkpoint id " + other_id) != std::string::npos);
        CHECK(msg.find(other_path) != std::string::npos);
    }
    CHECK_NOTHROW(other.decode(obj, queries, {.force = true}));

    // A file without checkpoint_id is identified by its fingerprint, as before: it refuses
    // the checkpoint's NeMO and accepts its own.
    const nemo::Model plain = nemo::Model::load(kGolden + "model.safetensors");
    CHECK(plain.identity() == SafeTensorsFile::open(kGolden + "model.safetensors").fingerprint());
    CHECK(plain.identity().size() == 16);
    try {
        plain.decode(obj, queries);
        FAIL("a file without checkpoint_id decoded a NeMO of a checkpoint id");
    } catch (const nemo::Error& e) {
        const std::string msg = e.what();
        INFO(msg);
        CHECK(msg.find("file fingerprint " + plain.identity()) != std::string::npos);
        CHECK(msg.find("checkpoint id " + kId) != std::string::npos);
    }
    const nemo::NemoObject own = plain.encode(images(inputs, "template_images"), points);
    CHECK(own.model_fingerprint == plain.identity());
    CHECK_NOTHROW(plain.decode(own, queries));
    CHECK_THROWS_AS(f32.decode(own, queries), nemo::Error);
}

TEST_CASE("identity: a malformed checkpoint_id is refused naming the file", "[identity]") {
    TmpDir tmp;
    const std::vector<std::string> bad = {
        "",                                  // empty
        "0123456789abcde",                   // 15 digits, too short
        std::string(129, 'a'),               // too long
        "0123456789ABCDEF0123456789ABCDEF",  // upper case
        "0123456789abcdef0123456789abcdeg",  // not hex
        "checkpoint:0123456789abcdef",       // an identity, not an id
        std::string("0123456789abcdef\n\x01", 18),
    };
    int i = 0;
    for (const std::string& id : bad) {
        const std::string path =
            copy_model(tmp.dir, "bad" + std::to_string(i++) + ".safetensors", DType::BF16, id);
        const std::string msg = load_error(path);
        INFO(msg);
        CHECK(msg.find(path) != std::string::npos);
        CHECK(msg.find("checkpoint_id") != std::string::npos);
        CHECK(msg.find("lowercase hex digits") != std::string::npos);
        CHECK(msg.find('\n') == std::string::npos);  // escaped, one line
    }
    // 16 and 128 digits are the bounds.
    for (size_t n : {size_t(16), size_t(128)}) {
        const std::string id(n, '7');
        const std::string path =
            copy_model(tmp.dir, "ok" + std::to_string(n) + ".safetensors", DType::BF16, id);
        CHECK(nemo::Model::load(path).identity() == "checkpoint:" + id);
        CHECK(nemo::weights::checkpoint_id(SafeTensorsFile::open(path), path) == id);
    }
}

TEST_CASE("identity: described for messages", "[identity]") {
    using nemo::weights::describe_identity;
    CHECK(describe_identity("") == "none");
    CHECK(describe_identity("0123456789abcdef") == "file fingerprint 0123456789abcdef");
    CHECK(describe_identity("checkpoint:" + kId) == "checkpoint id " + kId);
}
