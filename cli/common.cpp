#include "cli/common.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <unistd.h>

#include "cli/option_values.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"

namespace nemo::cli {

bool show_help(const Args& a, const char* usage, const std::vector<OptionSpec>& specs) {
    if (!a.help()) return false;
    std::printf("%s\n%s", usage, options_help(specs).c_str());
    return true;
}

void check_writable_parent(const std::string& path) {
    const auto parent = std::filesystem::absolute(path).parent_path();
    NEMO_CHECK(std::filesystem::is_directory(parent), path, ": directory ", parent.string(),
               " does not exist");
}

std::vector<OptionSpec> with_common(std::vector<OptionSpec> specs) {
    // A command that loads a model (it has --weights) takes its arithmetic beside it,
    // unless it names its own --precision.
    const auto named = [&](const char* name) {
        return std::find_if(specs.begin(), specs.end(), [&](const OptionSpec& s) { return s.name == name; });
    };
    if (const auto w = named("weights"); w != specs.end() && named("precision") == specs.end())
        specs.insert(w + 1, {"precision", "f32|bf16|int8",
                             "arithmetic of the weight products (default f32: PyTorch's "
                             "numbers; bf16: weights and, where the CPU has bf16 dot "
                             "products, activations rounded to bf16, faster; int8: 8-bit "
                             "dot products, faster on CPUs with VNNI or Arm dotprod, less "
                             "exact (on our vitb14 test model 2e-2 pts3d error, 0.7 % of "
                             "mask pixels): measure it on yours with nemo compare-precision)"});
    specs.push_back({"threads", "N", "threads to use (default: all cores)"});
    specs.push_back({"quiet", "", "no progress or timing lines on stderr"});
    return specs;
}

Reporter start(const Args& args) {
    const int threads = args.get_int("threads", 0);
    NEMO_CHECK(threads >= 0, "--threads must be >= 0, got ", threads);
    set_num_threads(threads);
    Reporter r;
    r.quiet = args.flag("quiet");
    return r;
}

void Reporter::progress(const std::string& line) const {
    if (!quiet) std::fprintf(stderr, "%s\n", line.c_str());
}

void Reporter::summary(const std::string& command, const std::string& detail) const {
    if (!quiet)
        std::fprintf(stderr, "nemo %s: %s in %.2f s (%d threads)\n", command.c_str(),
                     detail.c_str(), total.seconds(), num_threads());
}

std::filesystem::path executable_dir() {
    std::error_code ec;
    const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
    return ec ? std::filesystem::path() : exe.parent_path();
}

std::string weights_path(const Args& args) {
    if (auto w = args.get("weights")) return *w;
    if (const char* env = std::getenv("NEMO_DEFAULT_WEIGHTS")) return env;
    // Next to an installed binary (share/nemo), else the source tree it was built from.
    if (const auto bin = executable_dir(); !bin.empty()) {
        const auto installed = bin.parent_path() / "share/nemo/default/model.safetensors";
        if (std::filesystem::exists(installed)) return installed.string();
    }
    return std::string(NEMO_SOURCE_DIR) + "/weights/default/model.safetensors";
}

nemo_precision precision_value(const Args& args, const std::string& name) {
    const std::string v = args.require(name);
    const std::optional<nemo_precision> p = api::precision_named(v);
    NEMO_CHECK(p, "--", name, " must be ", api::kPrecisionChoices, ", got \"", printable(v), "\"");
    return *p;
}

nemo_precision precision_option(const Args& args) {
    return args.get("precision") ? precision_value(args, "precision") : NEMO_PRECISION_DEFAULT;
}

const api::Model& open_model(const Args& args, const Reporter& r) {
    return open_model(args, precision_option(args), r);
}

const api::Model& open_model(const Args& args, nemo_precision precision, const Reporter& r) {
    const std::string path = weights_path(args);
    NEMO_CHECK(std::filesystem::exists(path), path, ": no such weights file",
               args.get("weights") ? "" : " (the bundled default; pass --weights)");
    const int threads = args.get_int("threads", 0);
    // A file replaced since (another size or time) is another model.
    std::error_code ec;
    const auto size = std::filesystem::file_size(path, ec);
    const auto time = std::filesystem::last_write_time(path, ec).time_since_epoch().count();
    const std::string key = path + '\n' + std::to_string(size) + '\n' + std::to_string(time) + '\n' +
                            std::to_string(int(precision)) + '\n' + std::to_string(threads);
    // Never freed: the models live until the process exits.
    static std::mutex mutex;
    static auto& models = *new std::map<std::string, std::unique_ptr<api::Model>>;
    std::lock_guard<std::mutex> lock(mutex);
    if (auto it = models.find(key); it != models.end()) return *it->second;
    Stopwatch w;
    // Without --precision the API loads f32, or a pre-packed file in its packed precision.
    auto m = std::make_unique<api::Model>(api::Model::load(path, api::LoadOptions(precision, threads)));
    const api::ModelInfo i = m->info();
    char line[256];
    std::snprintf(line, sizeof line, "loaded %s (S=%lld, d=%lld, %s) in %.2f s", path.c_str(),
                  (long long)i.image_size, (long long)i.width,
                  api::precision_name(i.precision).data(), w.seconds());
    r.progress(line);
    return *models.emplace(key, std::move(m)).first->second;
}

std::vector<api::Image> api_images(const std::vector<Tensor>& images) {
    std::vector<api::Image> v;
    for (const Tensor& t : images) v.push_back({t.data(), t.size(0), t.size(1)});
    return v;
}

Tensor tensor_of(const api::Array& a) {
    NEMO_CHECK(a.data && a.rank >= 1, "no array");
    return Tensor::alias(std::shared_ptr<const void>(a.data, [](const void*) {}), a.data,
                         std::span<const int64_t>(a.shape, size_t(a.rank)));
}

std::vector<Tensor> load_images(const std::vector<std::string>& paths) {
    std::vector<Tensor> out;
    out.reserve(paths.size());
    for (const std::string& p : paths) out.push_back(image_to_tensor(load_image(p)));
    return out;
}

Tensor square_image(std::vector<float> rgb, int64_t side) {
    const auto owner = std::make_shared<const std::vector<float>>(std::move(rgb));
    const std::array<int64_t, 3> shape{side, side, 3};
    return Tensor::alias(owner, owner->data(), shape);
}

Tensor tensor_of(api::LoadedImage image) {
    const auto owner = std::make_shared<const api::LoadedImage>(std::move(image));
    const std::array<int64_t, 3> shape{owner->height(), owner->width(), 3};
    return Tensor::alias(owner, owner->data(), shape);
}

OptionSpec resize_option() {
    return {"resize", "official|model",
            "official (default): the official loaders' 8-bit S x S input (a file stretched to S x S, "
            "a box or centre square cut, then Pillow's bicubic); model: the model's own transform "
            "(shorter side to S, centre crop, in float)"};
}

bool official_resize(const Args& args) {
    const std::string v = args.get("resize").value_or("official");
    NEMO_CHECK(v == "official" || v == "model", "--resize must be official or model, got '", v, "'");
    return v == "official";
}

std::vector<RgbImage> load_rgb(const std::vector<std::string>& paths) {
    std::vector<RgbImage> out;
    out.reserve(paths.size());
    for (const std::string& p : paths) out.push_back(load_image(p));
    return out;
}

namespace {

// The official loaders' input of each image (cut by `options`), or (model) the image.
std::vector<Tensor> inputs(const std::vector<RgbImage>& images, bool official, int64_t side,
                           const api::OfficialOptions& options) {
    std::vector<Tensor> out;
    out.reserve(images.size());
    for (const RgbImage& im : images)
        out.push_back(official ? tensor_of(api::official_image(im.pixels.data(), im.height, im.width, side, options))
                               : image_to_tensor(im));
    return out;
}

}  // namespace

std::vector<Tensor> file_inputs(const std::vector<RgbImage>& images, bool official, int64_t side) {
    return inputs(images, official, side, {});
}

std::vector<Tensor> frame_inputs(const std::vector<RgbImage>& images, bool official, int64_t side) {
    return inputs(images, official, side, api::OfficialOptions::centre());
}

api::Box frame_box(const api::Model& m, int64_t h, int64_t w, bool official) {
    return official ? centre_square(h, w, true) : m.crop_box(h, w);
}

Tensor box_crop(const RgbImage& image, const api::Box& b, bool official, int64_t side) {
    const int64_t x0 = int64_t(std::floor(b.x0)), y0 = int64_t(std::floor(b.y0)), s = std::lround(b.x1 - b.x0);
    if (official)
        return tensor_of(api::official_image(image.pixels.data(), image.height, image.width, side,
                                             api::OfficialOptions::box(x0, y0, s)));
    const Tensor t = image_to_tensor(image);
    return square_image(api::crop_image({t.data(), t.size(0), t.size(1)}, x0, y0, s), s);
}

api::Box centre_square(int64_t h, int64_t w, bool official) {
    const int64_t s = std::min(h, w);
    const auto offset = [&](int64_t n) {
        const int64_t half = (n - s) / 2;
        return official || (n - s) % 2 == 0 || half % 2 == 0 ? half : half + 1;  // x.5 to even
    };
    const double x0 = double(offset(w)), y0 = double(offset(h));
    return {x0, y0, x0 + double(s), y0 + double(s)};
}

api::Intrinsics parse_intrinsics(const Args& args) {
    return intrinsics_value(args.require("intrinsics"), args.command());
}

api::Box parse_box(const Args& args, const std::string& name) {
    return box_value(args.require(name), args.command(), name);
}

nlohmann::json matrix_json(const double (&T)[16]) {
    nlohmann::json j = nlohmann::json::array();
    for (int r = 0; r < 4; ++r) {
        nlohmann::json row = nlohmann::json::array();
        for (int c = 0; c < 4; ++c) row.push_back(T[r * 4 + c]);
        j.push_back(row);
    }
    return j;
}

nlohmann::json pose_json(const api::Pose& p) {
    nlohmann::json j;
    j["ok"] = p.ok != 0;
    j["T"] = matrix_json(p.T);
    j["inlier_ratio"] = p.inlier_ratio;
    j["valid_points"] = p.valid_points;
    j["inliers"] = p.inliers;
    if (!p.ok) j["reason"] = std::string(p.reason);
    return j;
}

nlohmann::json box_json(const api::Box& b) { return {b.x0, b.y0, b.x1, b.y1}; }

nlohmann::json icp_json(const api::IcpResult& r) {
    nlohmann::json j = {{"ok", r.ok != 0},
                        {"scale", r.scale},
                        {"inlier_rmse", r.inlier_rmse},
                        {"inliers", r.inliers},
                        {"correspondences", r.correspondences},
                        {"depth_points", r.target_points},
                        {"iterations", r.iterations}};
    if (!r.ok) j["reason"] = std::string(r.reason);
    return j;
}

void write_cloud(const std::string& path, const float* xyz, const uint8_t* rgb, size_t n, bool ascii) {
    api::save_ply(path, {xyz, 3 * n}, {rgb, 3 * n}, ascii);
}

void write_json(const std::string& path, const nlohmann::json& j) {
    const std::string text = j.dump(1) + "\n";
    AtomicFile f(path);
    f.write(text.data(), text.size());
    f.commit();
}

void make_dir(const std::string& dir) {
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    NEMO_CHECK(!ec && std::filesystem::is_directory(dir), dir, ": cannot create directory (",
               ec ? ec.message() : "exists and is not a directory", ")");
}

namespace {

void bounds(const float* p, int64_t n, double scale, std::array<double, 3>& lo,
            std::array<double, 3>& hi) {
    lo = {1e30, 1e30, 1e30};
    hi = {-1e30, -1e30, -1e30};
    for (int64_t i = 0; i < n; ++i)
        for (int c = 0; c < 3; ++c) {
            lo[c] = std::min(lo[c], scale * p[i * 3 + c]);
            hi[c] = std::max(hi[c], scale * p[i * 3 + c]);
        }
}

}  // namespace

void nemo_bounds(const api::Nemo& nemo, double scale, std::array<double, 3>& lo,
                 std::array<double, 3>& hi) {
    const api::Array a = nemo.tensor(NEMO_SURFACE_POINTS);
    bounds(a.data, a.shape[0], scale, lo, hi);
}

}  // namespace nemo::cli
