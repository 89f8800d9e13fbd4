// One loaded Model shared by several std::threads at once, each encoding or decoding its own
// inputs: every result is bit-identical to the same call made alone (the Model promises
// const methods safe to call concurrently; the kernels' per-thread scratch must not leak
// between calls).
#include <catch2/catch.hpp>

#include <cstring>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "core/error.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "weights/safetensors.hpp"

using nemo::Tensor;

namespace {

const char* const kModels[] = {"postnorm_posenc", "prenorm_bnout"};

std::string golden_file(const std::string& model, const std::string& file) {
    return std::string(NEMO_TESTS_DIR) + "/golden/" + model + "/" + file;
}

std::vector<Tensor> images(const nemo::weights::SafeTensorsFile& f, const std::string& name) {
    const Tensor batch = f.load(name);
    std::vector<Tensor> out;
    for (int64_t i = 0; i < batch.size(0); ++i) out.push_back(batch[i].clone());
    return out;
}

// Bit equality (NaN-safe: compares the bytes).
void require_identical(const Tensor& got, const Tensor& want, const std::string& what) {
    INFO(what);
    REQUIRE(got.shape() == want.shape());
    REQUIRE(std::memcmp(got.data(), want.data(), size_t(want.numel()) * sizeof(float)) == 0);
}

void require_identical(const nemo::NemoObject& got, const nemo::NemoObject& want,
                       const std::string& what) {
    require_identical(got.surface_points, want.surface_points, what + " surface_points");
    require_identical(got.features_3d, want.features_3d, what + " features_3d");
    require_identical(got.features_3d_updated, want.features_3d_updated,
                      what + " features_3d_updated");
    require_identical(got.distances, want.distances, what + " distances");
    require_identical(got.gradients, want.gradients, what + " gradients");
    require_identical(got.sample_points, want.sample_points, what + " sample_points");
}

void require_identical(const nemo::DecodedMaps& got, const nemo::DecodedMaps& want,
                       const std::string& what) {
    require_identical(got.pts3d, want.pts3d, what + " pts3d");
    require_identical(got.conf, want.conf, what + " conf");
    require_identical(got.depth_scaled, want.depth_scaled, what + " depth_scaled");
    require_identical(got.depth_scaled_conf, want.depth_scaled_conf, what + " depth_scaled_conf");
    require_identical(got.mask, want.mask, what + " mask");
    require_identical(got.mask_full, want.mask_full, what + " mask_full");
}

// Runs every job on its own thread at once; an exception in a job is returned as text.
std::vector<std::string> run_at_once(const std::vector<std::function<void()>>& jobs) {
    std::vector<std::string> errors(jobs.size());
    std::vector<std::thread> threads;
    for (size_t i = 0; i < jobs.size(); ++i)
        threads.emplace_back([&, i] {
            try {
                jobs[i]();
            } catch (const std::exception& e) {
                errors[i] = e.what();
            }
        });
    for (auto& t : threads) t.join();
    return errors;
}

// Per thread: its own templates (a subset/permutation of the golden ones, so no two
// threads compute the same thing) and its own point count and seed.
struct EncodeJob {
    std::vector<Tensor> templates;
    int64_t points;
    uint64_t seed;
};

std::vector<EncodeJob> encode_jobs(const nemo::weights::SafeTensorsFile& inputs) {
    const auto t = images(inputs, "template_images");
    std::vector<EncodeJob> jobs;
    jobs.push_back({t, 97, 1});
    jobs.push_back({{t.back(), t.front()}, 64, 2});
    jobs.push_back({{t[1]}, 131, 3});
    jobs.push_back({t, 97, 4});
    return jobs;
}

}  // namespace

TEST_CASE("concurrency: one model encodes from several threads at once", "[concurrency]") {
    for (const char* name : kModels) {
        INFO(name);
        const nemo::Model model = nemo::Model::load(golden_file(name, "model.safetensors"));
        const auto inputs = nemo::weights::SafeTensorsFile::open(golden_file(name, "inputs.safetensors"));
        const auto jobs = encode_jobs(inputs);
        std::vector<nemo::NemoObject> alone;
        for (const auto& j : jobs) alone.push_back(model.encode(j.templates, j.points, j.seed));

        std::vector<nemo::NemoObject> together(jobs.size());
        std::vector<std::function<void()>> work;
        for (size_t i = 0; i < jobs.size(); ++i)
            work.push_back([&, i] {
                together[i] = model.encode(jobs[i].templates, jobs[i].points, jobs[i].seed);
            });
        const auto errors = run_at_once(work);
        for (size_t i = 0; i < jobs.size(); ++i) {
            INFO("thread " << i << ": " << errors[i]);
            REQUIRE(errors[i].empty());
            require_identical(together[i], alone[i], "encode thread " + std::to_string(i));
        }
    }
}

TEST_CASE("concurrency: encodes and decodes mixed on one model at once", "[concurrency]") {
    for (const char* name : kModels) {
        INFO(name);
        const nemo::Model model = nemo::Model::load(golden_file(name, "model.safetensors"));
        const auto inputs = nemo::weights::SafeTensorsFile::open(golden_file(name, "inputs.safetensors"));
        const auto jobs = encode_jobs(inputs);
        const auto queries = images(inputs, "query_images");
        // Decode inputs: two NeMOs, each with its own query set.
        const nemo::NemoObject nemo_a = model.encode(jobs[0].templates, jobs[0].points, jobs[0].seed);
        const nemo::NemoObject nemo_b = model.encode(jobs[1].templates, jobs[1].points, jobs[1].seed);
        const std::vector<Tensor> queries_b{queries.back()};
        const nemo::NemoObject both[] = {nemo_a, nemo_b};

        const nemo::NemoObject enc_alone[] = {
            model.encode(jobs[2].templates, jobs[2].points, jobs[2].seed),
            model.encode(jobs[3].templates, jobs[3].points, jobs[3].seed)};
        const nemo::DecodedMaps dec_alone[] = {model.decode(nemo_a, queries),
                                               model.decode(nemo_b, queries_b),
                                               model.decode(both, queries)};

        nemo::NemoObject enc_together[2];
        nemo::DecodedMaps dec_together[3];
        const auto errors = run_at_once({
            [&] { dec_together[0] = model.decode(nemo_a, queries); },
            [&] { enc_together[0] = model.encode(jobs[2].templates, jobs[2].points, jobs[2].seed); },
            [&] { dec_together[1] = model.decode(nemo_b, queries_b); },
            [&] { enc_together[1] = model.encode(jobs[3].templates, jobs[3].points, jobs[3].seed); },
            [&] { dec_together[2] = model.decode(both, queries); },
        });
        for (size_t i = 0; i < errors.size(); ++i) {
            INFO("job " << i << ": " << errors[i]);
            REQUIRE(errors[i].empty());
        }
        for (int i = 0; i < 2; ++i)
            require_identical(enc_together[i], enc_alone[i], "encode job " + std::to_string(i));
        for (int i = 0; i < 3; ++i)
            require_identical(dec_together[i], dec_alone[i], "decode job " + std::to_string(i));
    }
}

TEST_CASE("concurrency: an error in one thread leaves the others' results intact",
          "[concurrency]") {
    const char* name = kModels[0];
    const nemo::Model model = nemo::Model::load(golden_file(name, "model.safetensors"));
    const auto inputs = nemo::weights::SafeTensorsFile::open(golden_file(name, "inputs.safetensors"));
    const auto queries = images(inputs, "query_images");
    const nemo::NemoObject obj = model.encode(images(inputs, "template_images"), 80, 5);
    const nemo::DecodedMaps alone = model.decode(obj, queries);
    nemo::NemoObject foreign = obj;
    foreign.model_fingerprint = "0123456789abcdef";

    nemo::DecodedMaps together[2];
    const auto errors = run_at_once({
        [&] { together[0] = model.decode(obj, queries); },
        [&] { model.decode(foreign, queries); },
        [&] { together[1] = model.decode(obj, queries); },
    });
    CHECK(errors[0].empty());
    CHECK(errors[1].find("encoded with other weights") != std::string::npos);
    CHECK(errors[2].empty());
    require_identical(together[0], alone, "decode beside a failing call, 0");
    require_identical(together[1], alone, "decode beside a failing call, 1");
}
