#include "weights/loader.hpp"

#include <algorithm>
#include <cmath>

#include "core/error.hpp"

namespace nemo::weights {

namespace {

bool shape_matches(const std::vector<int64_t>& found, const std::vector<int64_t>& expected) {
    if (found.size() != expected.size()) return false;
    for (size_t i = 0; i < found.size(); ++i)
        if (expected[i] != -1 && expected[i] != found[i]) return false;
    return true;
}

Tensor placeholder(std::vector<int64_t> shape) {
    for (int64_t& d : shape)
        if (d == -1) d = 1;
    return Tensor(shape);
}

}  // namespace

Loader::Loader(const SafeTensorsFile& file, kernels::Precision precision,
               kernels::PackSink* sink)
    : file_(file), precision_(precision), sink_(sink), names_(file.names()) {
    if (!is_prepacked(file)) return;
    NEMO_CHECK(!sink, file.path(), ": is pre-packed already; pack the checkpoint it came from");
    source_ = std::make_unique<PrepackedSource>(file);
    NEMO_CHECK(source_->precision() == precision, file.path(), ": pre-packed for precision ",
               kernels::precision_name(source_->precision()), ", loaded with ",
               kernels::precision_name(precision), ": load it with --precision ",
               kernels::precision_name(source_->precision()),
               ", or pack the checkpoint again with that precision");
    source_->check_mapped_panels();
    for (const auto& [name, shape] : source_->folded()) names_.push_back(name);
}

const std::vector<std::string>& Loader::names() const { return names_; }

bool Loader::contains(const std::string& name) const {
    return file_.contains(name) || (source_ && source_->folded().count(name));
}

std::optional<std::vector<int64_t>> Loader::shape(const std::string& name) const {
    if (file_.contains(name)) return file_.info(name).shape;
    if (source_)
        if (const auto it = source_->folded().find(name); it != source_->folded().end())
            return it->second;
    return std::nullopt;
}

Tensor Loader::take(const std::string& name, std::vector<int64_t> shape) {
    return take(name, std::move(shape), false);
}

Tensor Loader::take_view(const std::string& name, std::vector<int64_t> shape) {
    return take(name, std::move(shape), true);
}

Tensor Loader::take(const std::string& name, std::vector<int64_t> shape, bool view) {
    if (source_ && source_->folded().count(name)) {
        problems_.push_back("tensor " + name + " was folded into a packed operator by `nemo "
                            "pack`, but this engine reads it directly: pack the checkpoint "
                            "again");
        return placeholder(std::move(shape));
    }
    if (!file_.contains(name)) {
        problems_.push_back("missing tensor " + name + " (expected shape " + shape_str(shape) +
                            ")");
        return placeholder(std::move(shape));
    }
    used_.insert(name);
    if (making_ == 0) kept_.insert(name);
    const TensorInfo& info = file_.info(name);
    if (!shape_matches(info.shape, shape)) {
        problems_.push_back("tensor " + name + " has shape " + shape_str(info.shape) +
                            ", expected " + shape_str(shape));
        return placeholder(std::move(shape));
    }
    try {
        Tensor t = view ? file_.view(name, info.shape) : file_.load(name);
        // A NaN/Inf weight would run silently into every map and pose: refuse it by name.
        if (const int64_t bad = first_non_finite(t.values()); bad >= 0) {
            problems_.push_back("tensor " + name + " holds a non-finite value (" +
                                std::to_string(t.data()[bad]) + " at flat index " +
                                std::to_string(bad) + ")");
            return placeholder(std::move(shape));
        }
        return t;
    } catch (const Error& e) {
        problems_.push_back(e.what());
        return placeholder(std::move(shape));
    }
}

Tensor Loader::take_optional(const std::string& name, std::vector<int64_t> shape) {
    if (!file_.contains(name)) return {};
    return take(name, std::move(shape));
}

bool Loader::has_prefix(const std::string& prefix) const {
    for (const std::string& n : names())
        if (n.compare(0, prefix.size(), prefix) == 0) return true;
    return false;
}

int Loader::count_indexed(const std::string& prefix) const {
    int i = 0;
    while (has_prefix(prefix + std::to_string(i) + ".")) ++i;
    return i;
}

// Ignored tensors count as used, which is all finish() needs to know about them.
void Loader::ignore(const std::string& name) { used_.insert(name); }

void Loader::finish() const {
    std::vector<std::string> all = problems_;
    for (const std::string& n : file_.names()) {
        if (used_.count(n) || (source_ && source_->read().count(n))) continue;
        all.push_back("unexpected tensor " + n + " (shape " + shape_str(file_.info(n).shape) +
                      "): nothing in the architecture uses it");
    }
    if (all.empty()) return;
    // A wholly wrong file can produce thousands of lines; the first ones tell the story.
    constexpr size_t kMaxListed = 100;
    std::string msg = "weights file " + file_.path() + " does not match the model (" +
                      std::to_string(all.size()) + " problem" + (all.size() > 1 ? "s" : "") +
                      "):";
    for (size_t i = 0; i < all.size() && i < kMaxListed; ++i) msg += "\n  " + all[i];
    if (all.size() > kMaxListed)
        msg += "\n  ... and " + std::to_string(all.size() - kMaxListed) + " more";
    throw Error(msg);
}

}  // namespace nemo::weights
