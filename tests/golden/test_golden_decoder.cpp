// Golden tests of the decoder's token stack: every kept token map tokens.<k>, from the
// reference's query tokens (backbone_out) and NeMO (features_3d_updated).
#include "golden_compare.hpp"

#include <algorithm>
#include <vector>

#include "nets/decoder.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"

using nemo::Tensor;

namespace {

constexpr double kBound = 1e-5;

}  // namespace

TEST_CASE("golden decoder tokens.<k>", "[golden][decoder]") {
    for (const char* model : golden::kModels) {
        const auto file = golden::open(model, "model.safetensors");
        const auto config = nemo::weights::ModelConfig::from_json(*file.metadata("config"), file.path());
        nemo::weights::Loader loader(file);
        const auto td = nemo::nets::TokenDecoder::load(loader, "dense_xyz_mapping.", config);
        const auto enc = golden::open(model, "encoder.safetensors");
        const auto dec = golden::open(model, "decoder.safetensors");

        const auto memory = td.project_memory(enc.load("features_3d_updated"));
        const nemo::nets::TokenDecoder::Memory* one[] = {&memory};
        const Tensor queries = dec.load("backbone_out");
        const std::vector<Tensor> kept = td.forward(queries, one);

        int stored = 0;
        while (dec.contains("tokens." + std::to_string(stored))) ++stored;
        INFO(model << ": the engine keeps " << kept.size() << " token maps, the reference "
                   << stored);
        REQUIRE(int(kept.size()) == stored);
        for (int k = 0; k < stored; ++k) {
            const std::string name = "tokens." + std::to_string(k);
            golden::check(model, "decoder", name, kept[size_t(k)], dec.load(name), kBound);
        }

        // The same NeMO given once per query block must give the same maps (the batched,
        // per-block memory path), and a NeMO-major batch of two NeMOs must decode each
        // against its own memory: the second NeMO here is the first with its point order
        // reversed (attention is permutation invariant over memory rows).
        const Tensor f = enc.load("features_3d_updated");
        const int64_t n = f.size(0), d = f.size(1);
        Tensor reversed = Tensor::empty({n, d});
        for (int64_t i = 0; i < n; ++i)
            std::copy_n(f.data() + (n - 1 - i) * d, d, reversed.data() + i * d);
        const auto memory2 = td.project_memory(reversed);
        const int64_t b = queries.size(0);
        std::vector<Tensor> twice_parts = {queries, queries};
        const Tensor batch = nemo::cat0(twice_parts);
        std::vector<const nemo::nets::TokenDecoder::Memory*> per_block;
        for (int64_t i = 0; i < b; ++i) per_block.push_back(&memory);
        for (int64_t i = 0; i < b; ++i) per_block.push_back(&memory2);
        const std::vector<Tensor> kept2 = td.forward(batch, per_block);
        REQUIRE(kept2.size() == kept.size());
        for (int k = 0; k < stored; ++k) {
            const std::string name = "tokens." + std::to_string(k);
            const Tensor want = dec.load(name);
            golden::check(model, "decoder (NeMO-major batch, NeMO 0)", name,
                          kept2[size_t(k)].slice(0, b), want, kBound);
            golden::check(model, "decoder (NeMO-major batch, NeMO 1 = reversed points)", name,
                          kept2[size_t(k)].slice(b, 2 * b), want, kBound);
        }
    }
}
