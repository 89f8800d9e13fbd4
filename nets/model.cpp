#include "nets/model.hpp"

#include <malloc.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <optional>
#include <vector>

#include "core/error.hpp"
#include "core/log.hpp"
#include "core/timer.hpp"
#include "kernels/gemm.hpp"
#include "kernels/scratch.hpp"
#include "nets/preprocess.hpp"
#include "weights/identity.hpp"
#include "weights/loader.hpp"
#include "weights/pack_cache.hpp"
#include "weights/prepacked.hpp"
#include "weights/safetensors.hpp"

namespace nemo {

struct Model::Impl {
    std::string path;  // the weights file, which is not kept mapped once loaded
    weights::ModelConfig config;
    std::string identity;  // weights/identity.hpp: checkpoint:<id> or the file fingerprint
    nets::Backbone backbone;
    nets::Encoder encoder;
    nets::TokenDecoder decoder;
    std::optional<nets::DptHead> dpt;        // head_type dpt
    std::optional<nets::LinearHead> linear;  // head_type linear
    int64_t grid = 0;
    kernels::Precision precision = kernels::Precision::f32;

    DecodedMaps head(std::span<const Tensor> kept) const {
        return dpt ? dpt->forward(kept, grid) : linear->forward(kept, grid);
    }
};

namespace {

constexpr const char* kModelFormat = "nemo-model";
const std::string kDense = "dense_xyz_mapping.";

// NaN/Inf in an input would run silently into every map and the pose: refuse it by name.
void check_finite(const Tensor& t, const std::string& what) {
    const int64_t bad = first_non_finite(t.values());
    NEMO_CHECK(bad < 0, what, " holds a non-finite value (", bad < 0 ? 0.f : t.data()[bad],
               " at flat index ", bad, " of ", t.shape_str(), ")");
}

void check_images_finite(std::span<const Tensor> images, const char* what) {
    for (size_t i = 0; i < images.size(); ++i)
        check_finite(images[i], std::string(what) + " " + std::to_string(i));
}

// An error's first line, for a one-line note.
std::string first_line(const std::string& s) { return s.substr(0, s.find('\n')); }

}  // namespace

Model Model::build(const std::string& weights_path, const LoadOptions& options,
                   const BuildMode& mode) {
    auto file = weights::SafeTensorsFile::open(weights_path);
    const auto format = file.metadata("format");
    NEMO_CHECK(format && *format == kModelFormat, weights_path, ": not a nemo model file (metadata "
               "format is ", format ? "\"" + *format + "\"" : std::string("missing"),
               ", expected \"", kModelFormat, "\")");
    const auto config_json = file.metadata("config");
    NEMO_CHECK(config_json.has_value(), weights_path, ": metadata has no \"config\"");

    weights::Loader loader(file, options.precision, mode.recorder);
    auto impl = std::make_shared<Impl>(Impl{
        mode.source.empty() ? weights_path : mode.source, weights::ModelConfig::from_json(*config_json, weights_path),
        loader.prepacked() ? loader.prepacked()->identity()
                           : weights::model_identity(file, weights_path),
        {}, {}, {}, {}, {}, 0});
    const weights::ModelConfig& cfg = impl->config;
    NEMO_CHECK(cfg.backbone_name == "dinov2", weights_path, ": backbone_name \"",
               cfg.backbone_name, "\" is unsupported (only dinov2)");
    NEMO_CHECK(cfg.head_type == "dpt" || cfg.head_type == "linear", weights_path,
               ": head_type \"", cfg.head_type, "\" is unsupported (dpt or linear)");

    // Build every module, collecting what goes wrong, so one error lists it all. The weights
    // are read once, straight from the mapping into their packed form (Loader::take_view);
    // the mapping goes with `file` at the end of this function.
    impl->precision = options.precision;
    std::vector<std::string> problems;
    auto build = [&](const char* what, auto&& fn) {
        try {
            fn();
        } catch (const Error& e) {
            problems.push_back(std::string(what) + ": " + e.what());
        }
    };
    build("backbone", [&] {
        impl->backbone = nets::Backbone::load(loader, cfg.backbone_out_dim, cfg.img_size);
    });
    build("encoder", [&] { impl->encoder = nets::Encoder::load(loader, cfg); });
    build("decoder", [&] { impl->decoder = nets::TokenDecoder::load(loader, kDense, cfg); });
    build("head", [&] {
        if (cfg.head_type == "dpt")
            impl->dpt = nets::DptHead::load(loader, kDense + "regression_head.", cfg);
        else
            impl->linear = nets::LinearHead::load(loader, kDense + "regression_head.", cfg);
    });
    if (problems.empty()) {
        // Widths that must agree across modules (the published code fixes them by config).
        const auto& bb = impl->backbone;
        if (bb.patch_size() != cfg.patch_size)
            problems.push_back("backbone.patch_embed.proj.weight has patch " +
                               std::to_string(bb.patch_size()) + " but the config says patch_size " +
                               std::to_string(cfg.patch_size));
        if (bb.out_dim() != impl->encoder.d || bb.out_dim() != impl->decoder.width())
            problems.push_back("widths disagree: backbone_out " + std::to_string(bb.out_dim()) +
                               ", point encoder " + std::to_string(impl->encoder.d) +
                               ", decoder " + std::to_string(impl->decoder.width()));
        if (impl->dpt && impl->decoder.kept_maps() < 4)
            problems.push_back("the DPT head needs 4 token maps, the decoder keeps " +
                               std::to_string(impl->decoder.kept_maps()));
    }
    try {
        loader.finish();
    } catch (const Error& e) {
        problems.push_back(e.what());
    }
    if (problems.size() == 1) throw Error(problems[0]);  // already names the file
    if (!problems.empty()) {
        std::string msg = weights_path + ": cannot build the model:";
        for (const auto& p : problems) msg += "\n" + p;
        throw Error(msg);
    }
    if (mode.recorder && mode.to_cache) {
        try {
            std::filesystem::create_directories(std::filesystem::path(mode.out_path).parent_path());
            mode.recorder->write(file, loader.kept(), options.precision, impl->identity,
                                 mode.out_path);
            log(LogLevel::info, "packed " + weights_path + " for fast loading, once: " +
                                mode.out_path + " (" + weights::kCacheDirEnv + "=off: no cache)");
        } catch (const std::exception& e) {  // Error or std::filesystem::filesystem_error
            log(LogLevel::warning, "cannot cache the packed weights of " + weights_path + " (" +
                                first_line(e.what()) + "); loaded without the cache");
        }
    } else if (mode.recorder) {
        mode.recorder->write(file, loader.kept(), options.precision, impl->identity,
                             mode.out_path);
    }
    impl->grid = cfg.img_size / impl->backbone.patch_size();
    kernels::release_scratch();  // the fused DPT packs' products grew it at load
#ifdef __GLIBC__
    // Loading freed many temporaries between the packed weights; give the heap's free
    // pages back (about 25 MB at vitb14).
    malloc_trim(0);
#endif
    Model m;
    m.impl_ = std::move(impl);
    return m;
}

Model Model::load(const std::string& weights_path, const LoadOptions& options) {
    const std::string dir = options.cache ? weights::cache_directory(options.cache_dir) : "";
    if (dir.empty()) return build(weights_path, options, {});
    std::string identity, cached;
    {
        const auto file = weights::SafeTensorsFile::open(weights_path);
        // A pre-packed file is what the cache would hold; anything else not a model is
        // refused by build(), with its message.
        if (weights::is_prepacked(file) || file.metadata("format") != kModelFormat)
            return build(weights_path, options, {});
        identity = weights::model_identity(file, weights_path);
        cached = weights::cache_file(dir, file, identity, options.precision);
    }
    std::error_code ec;
    if (std::filesystem::exists(cached, ec)) {
        try {
            Model m = build(cached, options, {nullptr, {}, false, weights_path});
            NEMO_CHECK(m.identity() == identity, cached, ": the packing of another model (",
                       weights::describe_identity(m.identity()), ")");
            return m;
        } catch (const Error& e) {  // damaged, truncated, of another packing version
            log(LogLevel::warning, "cannot use the cached packing of " + weights_path + " (" +
                                first_line(e.what()) + "); packing it again");
        }
    }
    weights::PackRecorder recorder;
    return build(weights_path, options, {&recorder, cached, true, {}});
}

void Model::pack(const std::string& weights_path, const std::string& out_path,
                 const LoadOptions& options) {
    weights::PackRecorder recorder;
    build(weights_path, options, {&recorder, out_path, false, {}});
}

const std::string& Model::path() const { return impl_->path; }
const weights::ModelConfig& Model::config() const { return impl_->config; }
kernels::Precision Model::precision() const { return impl_->precision; }
const std::string& Model::identity() const { return impl_->identity; }
int64_t Model::image_size() const { return impl_->config.img_size; }
int64_t Model::token_grid() const { return impl_->grid; }
int64_t Model::width() const { return impl_->encoder.d; }
const nets::Backbone& Model::backbone() const { return impl_->backbone; }
const nets::Encoder& Model::encoder() const { return impl_->encoder; }
const nets::TokenDecoder& Model::token_decoder() const { return impl_->decoder; }
const nets::DptHead* Model::dpt_head() const { return impl_->dpt ? &*impl_->dpt : nullptr; }
const nets::LinearHead* Model::linear_head() const {
    return impl_->linear ? &*impl_->linear : nullptr;
}

NemoObject Model::encode_preprocessed(const Tensor& templates, const Tensor& sample_points) const {
    NEMO_CHECK(templates.dim() == 4 && templates.size(1) == image_size() &&
                   templates.size(2) == image_size() && templates.size(3) == 3,
               "encode: templates must be [t, ", image_size(), ", ", image_size(), ", 3], got ",
               templates.shape_str());
    check_finite(templates, "encode: templates");
    check_finite(sample_points, "encode: sample_points");
    const Tensor tokens = impl_->backbone.forward(templates);
    const nets::EncoderOutput out = impl_->encoder.encode(tokens, sample_points);
    return nets::make_nemo_object(out, impl_->identity, int(templates.size(0)),
                                  int(image_size()));
}

NemoObject Model::encode(std::span<const Tensor> templates, const Tensor& sample_points) const {
    NEMO_CHECK(!templates.empty(), "encode: no template images");
    check_images_finite(templates, "encode: template image");
    return encode_preprocessed(preprocess_images(templates, image_size()), sample_points);
}

NemoObject Model::encode(std::span<const Tensor> templates, int64_t num_points,
                         uint64_t seed) const {
    return encode(templates, nets::random_sample_points(num_points, seed));
}

void Model::check_nemo(const NemoObject& nemo, bool force, const char* what) const {
    // The identity first: a NeMO of other weights is the likely cause of any mismatch.
    NEMO_CHECK(force || nemo.model_fingerprint == impl_->identity, what,
               ": the NeMO was encoded with other weights (its model: ",
               weights::describe_identity(nemo.model_fingerprint), "; these weights ", path(),
               ": ", weights::describe_identity(impl_->identity), "); force to decode anyway");
    NEMO_CHECK(nemo.features_3d_updated.defined() && nemo.features_3d_updated.dim() == 2 &&
                   nemo.features_3d_updated.size(1) == width(),
               what, ": the NeMO's features_3d_updated must be [n, ", width(), "], got ",
               nemo.features_3d_updated.defined() ? nemo.features_3d_updated.shape_str()
                                                  : std::string("nothing"));
    check_finite(nemo.features_3d_updated, std::string(what) + ": the NeMO's features_3d_updated");
}

Model::Memory Model::project(const NemoObject& nemo, bool force) const {
    check_nemo(nemo, force, "decode");
    return impl_->decoder.project_memory(nemo.features_3d_updated);
}

namespace {

// The blocks of a batch: block b decodes query query_of[b] against memories[b]. nemo_of
// empty: NeMO-major, block k * Q + q = query q against NeMO k; else block i = query i
// against NeMO nemo_of[i].
void pair_blocks(std::span<const Model::Memory> memories, int64_t Q,
                 std::span<const int64_t> nemo_of, std::vector<const Model::Memory*>& per_block,
                 std::vector<int64_t>& query_of) {
    NEMO_CHECK(!memories.empty(), "decode: no NeMO given");
    const int64_t K = int64_t(memories.size());
    if (nemo_of.empty()) {
        for (const Model::Memory& m : memories)
            for (int64_t q = 0; q < Q; ++q) {
                per_block.push_back(&m);
                query_of.push_back(q);
            }
        return;
    }
    NEMO_CHECK(int64_t(nemo_of.size()) == Q, "decode: ", Q, " queries for ", nemo_of.size(),
               " NeMO indices");
    for (int64_t i = 0; i < Q; ++i) {
        const int64_t k = nemo_of[size_t(i)];
        NEMO_CHECK(k >= 0 && k < K, "decode: NeMO index ", k, " of query ", i,
                   " out of range (", K, " NeMOs)");
        per_block.push_back(&memories[size_t(k)]);
        query_of.push_back(i);
    }
}

}  // namespace

void Model::check_queries(const Tensor& queries) const {
    const int64_t S = image_size();
    NEMO_CHECK(queries.dim() == 4 && queries.size(0) > 0 && queries.size(1) == S &&
                   queries.size(2) == S && queries.size(3) == 3,
               "decode: queries must be [Q, ", S, ", ", S, ", 3], got ", queries.shape_str());
    check_finite(queries, "decode: queries");
}

DecodedMaps Model::decode_preprocessed(const Tensor& queries, std::span<const Memory* const> memories,
                                       std::span<const int64_t> query_of, DecodeTimes* times) const {
    check_queries(queries);
    const int64_t g = impl_->grid;
    NEMO_CHECK(!memories.empty() && memories.size() == query_of.size(),
               "decode: ", memories.size(), " memories for ", query_of.size(), " query blocks");
    const int64_t Q = queries.size(0), B = int64_t(query_of.size());
    for (int64_t q : query_of)
        NEMO_CHECK(q >= 0 && q < Q, "decode: query index ", q, " out of range (", Q, " queries)");

    // The backbone runs once per query; blocks that reuse a query copy its tokens.
    DecodeTimes ignored;
    DecodeTimes& t = times ? *times : ignored;
    Stopwatch clock;
    const Tensor tokens = impl_->backbone.forward(queries);  // [Q, g*g, d]
    bool identity = B == Q;
    for (int64_t b = 0; identity && b < B; ++b) identity = query_of[size_t(b)] == b;
    Tensor batch = tokens;
    if (!identity) {
        const int64_t block = g * g * width();
        batch = Tensor::empty({B, g * g, width()});
        for (int64_t b = 0; b < B; ++b)
            std::memcpy(batch.data() + b * block, tokens.data() + query_of[size_t(b)] * block,
                        size_t(block) * sizeof(float));
    }
    t.backbone = clock.seconds();
    clock.restart();
    const auto decoded = impl_->decoder.forward(batch, memories);
    t.tokens = clock.seconds();
    clock.restart();
    DecodedMaps maps = impl_->head(decoded);
    t.head = clock.seconds();
    return maps;
}

DecodedMaps Model::decode_preprocessed(std::span<const NemoObject> nemos, const Tensor& queries,
                                       bool force) const {
    NEMO_CHECK(!nemos.empty(), "decode: no NeMO given");
    check_queries(queries);
    std::vector<Memory> memories;
    memories.reserve(nemos.size());
    for (const NemoObject& n : nemos) memories.push_back(project(n, force));
    std::vector<const Memory*> per_block;
    std::vector<int64_t> query_of;
    pair_blocks(memories, queries.size(0), {}, per_block, query_of);
    return decode_preprocessed(queries, per_block, query_of);
}

DecodedMaps Model::decode(std::span<const NemoObject> nemos, std::span<const Tensor> queries,
                          const DecodeOptions& options) const {
    NEMO_CHECK(!queries.empty(), "decode: no query images");
    check_images_finite(queries, "decode: query image");
    NEMO_CHECK(!nemos.empty(), "decode: no NeMO given");
    Stopwatch clock;
    std::vector<Memory> memories;
    memories.reserve(nemos.size());
    for (const NemoObject& n : nemos) memories.push_back(project(n, options.force));
    const double projecting = clock.seconds();
    DecodedMaps maps = decode(memories, queries, options);
    if (options.times) options.times->tokens += projecting;
    return maps;
}

DecodedMaps Model::decode(std::span<const Memory> memories, std::span<const Tensor> queries,
                          const DecodeOptions& options) const {
    NEMO_CHECK(!queries.empty(), "decode: no query images");
    check_images_finite(queries, "decode: query image");
    std::vector<const Memory*> per_block;
    std::vector<int64_t> query_of;
    pair_blocks(memories, int64_t(queries.size()), options.nemo_of, per_block, query_of);
    Stopwatch clock;
    const Tensor pre = preprocess_images(queries, image_size());
    if (options.times) options.times->preprocess = clock.seconds();
    return decode_preprocessed(pre, per_block, query_of, options.times);
}

DecodedMaps Model::decode(const NemoObject& nemo, std::span<const Tensor> queries,
                          const DecodeOptions& options) const {
    return decode(std::span<const NemoObject>(&nemo, 1), queries, options);
}

NemoObject Model::transform(const NemoObject& nemo, const Similarity& T, bool force) const {
    check_nemo(nemo, force, "transform");
    return nets::transformed(nemo, T, impl_->encoder);
}

NemoObject Model::update(const NemoObject& nemo, bool force) const {
    check_nemo(nemo, force, "update");
    nemo.validate("(to update)");
    NemoObject o = nemo;
    o.features_3d_updated = impl_->encoder.update_features(nemo.features_3d, nemo.surface_points);
    return o;
}

NemoObject Model::concat(std::span<const NemoObject> nemos, bool force) const {
    NEMO_CHECK(!nemos.empty(), "concat: no NeMO given");
    for (const NemoObject& n : nemos) check_nemo(n, force, "concat");
    NemoObject out = nemos[0];
    for (size_t i = 1; i < nemos.size(); ++i) out = nets::concatenate(out, nemos[i]);
    return out;
}

Model::DecodeFlops Model::decode_flops(int64_t nemos, int64_t queries, int64_t points) const {
    DecodeFlops f;
    const int64_t tokens = impl_->grid * impl_->grid;
    f.backbone = impl_->backbone.flops(queries, image_size());
    f.memory = double(nemos) * impl_->decoder.memory_flops(points);
    f.tokens = double(nemos * queries) * impl_->decoder.query_flops(tokens, points);
    f.head = impl_->dpt ? impl_->dpt->flops(nemos * queries, impl_->grid)
                        : impl_->linear->flops(nemos * queries, impl_->grid);
    return f;
}

}  // namespace nemo
