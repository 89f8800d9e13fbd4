// nemo compare-precision: what a cheaper precision costs on the user's own checkpoint,
// NeMO and images, against another precision (f32 by default), through the public API.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <numbers>
#include <optional>

#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/pose_options.hpp"

namespace nemo::cli {

namespace {

constexpr double kMaxPts3dError = 5e-2;     // the bound on the published model
constexpr double kMinMaskAgreement = 98.0;  // percent of pixels

bool on(float p) { return p > 0.5f; }  // a mask probability as a binary mask

// One image's differences between the maps under test (a) and the reference's (b), each
// S x S: pts3d [S*S, 3], masks [S*S].
struct Difference {
    double pts3d = 0;                          // ||a - b|| / ||b|| over the reference's modal pixels
    int64_t pixels = 0;                        // how many
    bool all_pixels = false;                   // its modal mask is empty: over every pixel
    double modal = 0, amodal = 0;              // percent of pixels whose binary masks agree
    api::Pose pose_a, pose_b;                  // with --intrinsics
    double rotation_deg = 0, translation = 0;  // between them, when both are found
};

double agreement(const float* a, const float* b, int64_t n) {
    int64_t same = 0;
    for (int64_t i = 0; i < n; ++i) same += on(a[i]) == on(b[i]);
    return 100.0 * double(same) / double(n);
}

// Relative L2 error of a against b over the pixels where `mask` is on (all when none is).
double relative_error(const float* a, const float* b, const float* mask, int64_t n, Difference& d) {
    d.pixels = 0;
    for (int64_t i = 0; i < n; ++i) d.pixels += on(mask[i]);
    d.all_pixels = d.pixels == 0;
    if (d.all_pixels) d.pixels = n;
    double diff = 0, norm = 0;
    for (int64_t i = 0; i < n; ++i) {
        if (!d.all_pixels && !on(mask[i])) continue;
        for (int c = 0; c < 3; ++c) {
            const double d = double(a[i * 3 + c]) - double(b[i * 3 + c]);
            diff += d * d;
            norm += double(b[i * 3 + c]) * double(b[i * 3 + c]);
        }
    }
    return std::sqrt(diff) / std::sqrt(norm);  // 0 / 0 = nan: no verdict on a zero map
}

// The angle of R_a R_b^T (degrees) and |t_a - t_b| of two 4x4 row-major poses.
void pose_difference(const double (&A)[16], const double (&B)[16], double& degrees, double& distance) {
    double trace = 0, t = 0;  // trace(R_a R_b^T) = sum of the elementwise products
    for (int r = 0; r < 3; ++r) {
        for (int c = 0; c < 3; ++c) trace += A[r * 4 + c] * B[r * 4 + c];
        t += (A[r * 4 + 3] - B[r * 4 + 3]) * (A[r * 4 + 3] - B[r * 4 + 3]);
    }
    degrees = std::acos(std::clamp((trace - 1) / 2, -1.0, 1.0)) * 180.0 / std::numbers::pi;
    distance = std::sqrt(t);
}

Difference compare(const api::Outputs& a, const api::Outputs& b, int64_t side) {
    const int64_t n = side * side;
    Difference d;
    const float* ref_mask = b.map(NEMO_MAP_MASK).data;
    d.pts3d = relative_error(a.map(NEMO_MAP_PTS3D).data, b.map(NEMO_MAP_PTS3D).data, ref_mask, n, d);
    d.modal = agreement(a.map(NEMO_MAP_MASK).data, ref_mask, n);
    d.amodal = agreement(a.map(NEMO_MAP_MASK_FULL).data, b.map(NEMO_MAP_MASK_FULL).data, n);
    return d;
}

// The poses' difference when both were found, else which precision's PnP failed and why.
std::string pose_text(const Difference& d, const std::string& pa, const std::string& pb) {
    char s[320];
    if (d.pose_a.ok && d.pose_b.ok)
        std::snprintf(s, sizeof s, "pose %.3f deg, %.4g apart", d.rotation_deg, d.translation);
    else if (!d.pose_a.ok && !d.pose_b.ok)
        std::snprintf(s, sizeof s, "PnP failed at both (%s: %s)", pb.c_str(), d.pose_b.reason);
    else
        std::snprintf(s, sizeof s, "PnP failed at %s only (%s)", (d.pose_a.ok ? pb : pa).c_str(),
                      d.pose_a.ok ? d.pose_b.reason : d.pose_a.reason);
    return s;
}

nlohmann::json pose_entry(const Difference& d) {
    nlohmann::json j = {{"ok", d.pose_a.ok != 0}, {"ok_against", d.pose_b.ok != 0}};
    if (d.pose_a.ok && d.pose_b.ok) {
        j["rotation_deg"] = d.rotation_deg;
        j["translation"] = d.translation;
    }
    if (!d.pose_a.ok) j["reason"] = std::string(d.pose_a.reason);
    if (!d.pose_b.ok) j["reason_against"] = std::string(d.pose_b.reason);
    return j;
}

}  // namespace

int cmd_compare_precision(int argc, char** argv) {
    char pts3d_help[160], mask_help[160];
    std::snprintf(pts3d_help, sizeof pts3d_help, "bound on every image's pts3d relative error (default %g)",
                  kMaxPts3dError);
    std::snprintf(mask_help, sizeof mask_help,
                  "bound on every image's modal and amodal mask agreement, percent (default %g)", kMinMaskAgreement);
    const auto specs = with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"precision", "f32|bf16|int8", "the precision under test (default int8)"},
            {"against", "f32|bf16|int8", "the reference precision (default f32)"},
            {"nemo", "OBJ", "the NeMO file"},
            {"intrinsics", "FX,FY,CX,CY", "camera intrinsics of the images: also compare the PnP poses"},
            {"max-pts3d-error", "X", pts3d_help},
            {"min-mask-agreement", "P", mask_help},
            {"json", "OUT", "also write every figure as JSON"},
            {"force", "", "use a NeMO encoded with other weights"},
            resize_option(),
        },
        pose_options()));
    Args a("compare-precision", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo compare-precision [--weights W] --nemo OBJ [--precision P] [--against Q] "
                     "[--intrinsics FX,FY,CX,CY] [--json OUT] IMAGE...\n\n"
                     "What a precision costs on your checkpoint, NeMO and images: the model is loaded "
                     "in --precision (default int8) and in --against (default f32), each image is "
                     "decoded in both (its centre square, as nemo reconstruct cuts a view: give "
                     "crops around the object) and one line per image on stdout gives\n"
                     "  pts3d: ||a - b|| / ||b||, a and b the --precision and --against pointmaps, "
                     "over the pixels where the --against modal mask is > 0.5 (all pixels when it "
                     "has none),\n"
                     "  modal, amodal: the percent of pixels where the two binary masks (> 0.5) "
                     "agree,\n"
                     "  with --intrinsics: the angle between the two PnP rotations (degrees) and the "
                     "distance between their translations (the pose's units), from the PnP of nemo "
                     "pose, or which PnP failed.\n"
                     "A last line gives the verdict: the worst pts3d error and mask agreement against "
                     "the bounds (poses are reported, not bounded). Exit status 0 within the bounds, "
                     "1 beyond them, 2 on an error. Progress goes to stderr.", specs))
        return 0;
    const Reporter r = start(a);
    const nemo_precision tested = a.get("precision") ? precision_value(a, "precision") : NEMO_PRECISION_INT8;
    const nemo_precision against = a.get("against") ? precision_value(a, "against") : NEMO_PRECISION_F32;
    const double max_error = a.get_double("max-pts3d-error", kMaxPts3dError);
    const double min_agree = a.get_double("min-mask-agreement", kMinMaskAgreement);
    NEMO_CHECK(max_error >= 0, "--max-pts3d-error must be >= 0, got ", max_error);
    NEMO_CHECK(min_agree >= 0 && min_agree <= 100, "--min-mask-agreement must be a percent in [0, 100], got ",
               min_agree);
    NEMO_CHECK(!a.positionals().empty(), "no images given (see nemo compare-precision --help)");
    std::optional<api::Intrinsics> K;
    if (a.get("intrinsics")) K = parse_intrinsics(a);
    if (auto j = a.get("json")) check_writable_parent(*j);
    const bool official = official_resize(a);
    const std::vector<RgbImage> files = load_rgb(a.positionals());
    const api::Nemo obj = api::Nemo::load(a.require("nemo"));
    const std::string pa(api::precision_name(tested)), pb(api::precision_name(against));
    const api::Model& ma = open_model(a, tested, r);
    const api::Model& mb = open_model(a, against, r);
    const int64_t S = mb.info().image_size;
    const api::PoseParams params = pose_params(a, mb.pose_params());
    const std::vector<Tensor> inputs = frame_inputs(files, official, S);
    const api::DecodeOptions decode = api::DecodeOptions::forced(a.flag("force"));

    nlohmann::json images = nlohmann::json::array();
    double worst_error = 0, worst_agree = 100, worst_deg = 0, worst_dist = 0;
    int failed_pnp = 0;
    for (size_t i = 0; i < files.size(); ++i) {
        const std::string& name = a.positionals()[i];
        r.progress("image " + std::to_string(i + 1) + "/" + std::to_string(files.size()) + ": " + name);
        const std::vector<api::Image> view = api_images({inputs[i]});
        const api::Outputs oa = ma.decode(obj, view, decode), ob = mb.decode(obj, view, decode);
        Difference d = compare(oa, ob, S);
        // NaN (a non-finite map) counts as the worst.
        worst_error = std::isnan(d.pts3d) || std::isnan(worst_error) ? NAN : std::max(worst_error, d.pts3d);
        worst_agree = std::min({worst_agree, d.modal, d.amodal});
        std::printf("%s: pts3d %.3e (%s%lld pixels), modal %.2f %%, amodal %.2f %%", name.c_str(), d.pts3d,
                    d.all_pixels ? "no modal pixels, all " : "", (long long)d.pixels, d.modal, d.amodal);
        nlohmann::json e = {{"image", name},
                            {"pts3d_relative_error", d.pts3d},
                            {"pts3d_pixels", d.pixels},
                            {"pts3d_all_pixels", d.all_pixels},
                            {"modal_agreement_percent", d.modal},
                            {"amodal_agreement_percent", d.amodal}};
        if (K) {
            const api::Box box = frame_box(mb, files[i].height, files[i].width, official);
            d.pose_a = oa.pose(0, box, *K, params);
            d.pose_b = ob.pose(0, box, *K, params);
            if (d.pose_a.ok && d.pose_b.ok) {
                pose_difference(d.pose_a.T, d.pose_b.T, d.rotation_deg, d.translation);
                worst_deg = std::max(worst_deg, d.rotation_deg);
                worst_dist = std::max(worst_dist, d.translation);
            } else {
                ++failed_pnp;
            }
            std::printf(", %s", pose_text(d, pa, pb).c_str());
            e["pose"] = pose_entry(d);
        }
        std::printf("\n");
        std::fflush(stdout);
        images.push_back(e);
    }

    const bool within = worst_error <= max_error && worst_agree >= min_agree;  // false on NaN
    char verdict[512];
    int n = std::snprintf(verdict, sizeof verdict,
                          "%s: %s against %s on %zu image(s): worst pts3d error %.3e (bound %g), worst "
                          "mask agreement %.2f %% (bound %g %%)",
                          within ? "within bounds" : "BEYOND BOUNDS", pa.c_str(), pb.c_str(), files.size(),
                          worst_error, max_error, worst_agree, min_agree);
    if (K)
        std::snprintf(verdict + n, sizeof verdict - size_t(n), "; worst pose %.3f deg, %.4g apart, %d PnP failure(s)",
                      worst_deg, worst_dist, failed_pnp);
    std::printf("%s\n", verdict);
    if (auto jp = a.get("json")) {
        nlohmann::json j = {{"precision", pa},
                            {"against", pb},
                            {"weights", weights_path(a)},
                            {"nemo", a.require("nemo")},
                            {"images", images},
                            {"max_pts3d_error", max_error},
                            {"min_mask_agreement_percent", min_agree},
                            {"worst_pts3d_error", worst_error},
                            {"worst_mask_agreement_percent", worst_agree},
                            {"within_bounds", within}};
        if (K) j["worst_pose"] = {{"rotation_deg", worst_deg}, {"translation", worst_dist}, {"pnp_failures", failed_pnp}};
        write_json(*jp, j);
    }
    r.summary("compare-precision", std::to_string(files.size()) + " image(s), " +
                                       (within ? "within bounds" : "beyond bounds"));
    return within ? 0 : 1;
}

}  // namespace nemo::cli
