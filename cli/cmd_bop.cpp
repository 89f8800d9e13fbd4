// nemo bop: a client of the public API (nemo/nemo.hpp) and the CLI's helpers (BOP files,
// options, images), in the pieces of cli/bop_job.hpp.
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>

#include "cli/bop_job.hpp"
#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/pose_options.hpp"

namespace nemo::cli {

namespace {

nlohmann::json read_json_file(const std::string& path, const std::string& what) {
    std::ifstream in(path);
    NEMO_CHECK(in, what, " ", path, ": cannot open");
    return parse_json_text(std::string(std::istreambuf_iterator<char>(in), {}), what, path);
}

std::string six(int id) {
    char b[16];
    std::snprintf(b, sizeof b, "%06d", id);
    return b;
}

std::vector<BopTarget> read_targets(const std::string& path) {
    return parse_targets(read_json_file(path, "targets file"), path);
}

// The BOP image file of a scene: rgb/ (PNG or JPEG as datasets store them) or gray/.
std::string bop_image(const std::string& scene_dir, int im) {
    for (const char* sub : {"rgb", "gray"})
        for (const char* ext : {".png", ".jpg"}) {
            const std::string p = scene_dir + "/" + sub + "/" + six(im) + ext;
            if (std::filesystem::exists(p)) return p;
        }
    fail("BOP dataset: no image ", six(im), " in ", scene_dir, "/rgb or gray");
}

// Detection, pose (and ICP with depth) of one target: a CSV line without its time per
// pose, the 2D detections, a failure entry per instance without a pose.
void bop_target(const BopTarget& t, const RgbImage& rgb, const Tensor& image,
                const std::optional<api::DepthImage>& depth, const api::Intrinsics& K,
                const api::Model& m, const api::Nemo& obj, const api::PoseParams& base,
                const api::DetectParams& dp, bool force, std::vector<std::string>& rows,
                std::vector<nlohmann::json>& dets, nlohmann::json& fails) {
    api::PoseParams params = base;
    params.nemo_scale = 1 / double(obj.info().mesh_to_nemo.scale);  // PnP in mesh units (mm for BOP models)
    const api::Detection det = m.detect(obj, api_images({image})[0], dp, force);
    for (size_t i = 0; i < det.size(); ++i) {
        const api::Box b = det.instance(i).box;
        dets.push_back({{"scene_id", t.scene}, {"image_id", t.image}, {"category_id", t.obj},
                        {"score", det.instance(i).score}, {"bbox", {b.x0, b.y0, b.x1 - b.x0, b.y1 - b.y0}}});
    }
    const auto fail_entry = [&](const std::string& reason) {
        fails.push_back({{"scene_id", t.scene}, {"im_id", t.image}, {"obj_id", t.obj}, {"reason", reason}});
    };
    const int found = int(det.size());
    const size_t kept = size_t(std::min(found, t.count));  // by descending score
    api::IcpParams icp;
    icp.estimate_scale = 0;  // the CAD model's size is metric
    const int64_t S = m.info().image_size;
    // The kept instances' crops, decoded batch by batch as detection_poses does.
    for (size_t b0 = 0; b0 < kept; b0 += size_t(dp.batch_size)) {
        const size_t b1 = std::min(kept, b0 + size_t(dp.batch_size));
        std::vector<api::Box> boxes;
        std::vector<Tensor> crops;
        for (size_t i = b0; i < b1; ++i) {
            boxes.push_back(det.instance(i).pose_box);
            crops.push_back(box_crop(rgb, boxes.back(), false, S));
        }
        const api::Outputs maps = m.decode(obj, api_images(crops), api::DecodeOptions::forced(force));
        for (size_t i = b0; i < b1; ++i) {
            const int64_t row = int64_t(i - b0);
            const api::Pose pose = maps.pose(row, boxes[i - b0], K, params);
            if (!pose.ok) {
                fail_entry("pose: " + std::string(pose.reason));
                continue;
            }
            std::array<double, 16> T;
            std::copy(pose.T, pose.T + 16, T.begin());
            if (depth) {
                const api::IcpResult r = maps.refine_pose(row, boxes[i - b0], K, pose, depth->depth(), obj.get(),
                                                          params, icp);
                if (r.ok) std::copy(r.T, r.T + 16, T.begin());
            }
            const std::array<double, 16> P = obj.mesh_pose(T);
            char line[512];
            std::snprintf(line, sizeof line, "%d,%d,%d,%.6g,%.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g,%.6f %.6f %.6f,",
                          t.scene, t.image, t.obj, det.instance(i).score, P[0], P[1], P[2], P[4], P[5], P[6], P[8],
                          P[9], P[10], P[3], P[7], P[11]);
            rows.push_back(line);
        }
    }
    for (int k = found; k < t.count; ++k)
        fail_entry("not detected (" + std::to_string(found) + " of " + std::to_string(t.count) + " instances found)");
}

}  // namespace

std::vector<OptionSpec> BopJob::specs() {
    return with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"dataset", "DIR", "BOP dataset folder (SPLIT/SCENE/scene_camera.json, rgb/, depth/, models/)"},
            {"split", "SPLIT", "the split folder (e.g. test)"},
            {"targets", "FILE", "targets JSON (e.g. test_targets_bop19.json)"},
            {"nemos", "DIR", "NeMOs named obj_OBJID.nemo (six digits), encoded with --mesh"},
            {"out", "X.csv", "BOP19 results; targets without a pose go to X.failures.json"},
            {"detections", "D.json", "also the 2D detections (BOP challenge JSON)"},
            {"icp", "", "refine each pose with the depth image by rigid ICP (the CAD scale is metric)"},
            {"force", "", "use NeMOs encoded with other weights"},
        },
        concat(detect_options(), pose_options())));
}

BopJob::BopJob(const Args& a, const Reporter& r)
    : r_(r), root_(a.require("dataset")), split_(a.require("split")), out_(a.require("out")),
      detections_(a.get("detections").value_or("")), icp_(a.flag("icp")), force_(a.flag("force")) {
    NEMO_CHECK(out_.size() > 4 && out_.substr(out_.size() - 4) == ".csv", "--out must end in .csv, got '", out_, "'");
    failures_path_ = out_.substr(0, out_.size() - 4) + ".failures.json";
    check_writable_parent(out_);
    if (!detections_.empty()) check_writable_parent(detections_);
    NEMO_CHECK(!a.get("nemo-scale"), "nemo bop takes the scale from each NeMO's mesh_to_nemo: no --nemo-scale");
    dp_ = detect_params(a);
    const std::vector<BopTarget> targets = read_targets(a.require("targets"));
    const nlohmann::json info = read_json_file(root_ + "/models/models_info.json", "BOP models info");
    for (const BopTarget& t : targets) {
        NEMO_CHECK(info.contains(std::to_string(t.obj)), "targets name object ", t.obj, ", which ", root_,
                   "/models/models_info.json does not list");
        if (nemos_.count(t.obj)) continue;
        const std::string p = a.require("nemos") + "/obj_" + six(t.obj) + ".nemo";
        NEMO_CHECK(std::filesystem::exists(p), "no NeMO for object ", t.obj, ": ", p, " does not exist");
        api::Nemo o = api::Nemo::load(p);
        NEMO_CHECK(o.info().has_mesh_to_nemo, p, " has no mesh_to_nemo: encode it with --mesh and --anchor-pose "
                                      "so that poses are in the model's frame");
        nemos_.emplace(t.obj, std::move(o));
    }
    model_ = &open_model(a, r);
    base_ = pose_params(a, model_->pose_params());
    // Images in the targets' order, each with its targets.
    for (const BopTarget& t : targets) {
        auto it = std::find_if(images_.begin(), images_.end(),
                               [&](const auto& e) { return e.first == std::make_pair(t.scene, t.image); });
        if (it == images_.end()) images_.push_back({{t.scene, t.image}, {t}});
        else it->second.push_back(t);
    }
}

const nlohmann::json& BopJob::cameras(int scene, const std::string& scene_dir) const {
    std::lock_guard<std::mutex> lock(cameras_mutex_);
    auto it = cameras_.find(scene);
    if (it == cameras_.end())
        it = cameras_.emplace(scene, read_json_file(scene_dir + "/scene_camera.json", "BOP scene camera")).first;
    return it->second;  // std::map entries stay where they are
}

BopImageResult BopJob::run(size_t ii) const {
    const auto [scene, im] = images_.at(ii).first;
    Stopwatch w;
    const std::string scene_dir = root_ + "/" + split_ + "/" + six(scene);
    const nlohmann::json& cams = cameras(scene, scene_dir);
    const api::Intrinsics K = bop_intrinsics(cams, im, scene_dir);
    const RgbImage rgb = load_rgb({bop_image(scene_dir, im)})[0];
    const Tensor image = image_to_tensor(rgb);
    std::optional<api::DepthImage> depth;
    const std::string depth_path = scene_dir + "/depth/" + six(im) + ".png";
    if (icp_ && !std::filesystem::exists(depth_path))
        r_.progress("  no " + depth_path + ": this image's poses are not refined");
    else if (icp_) {
        // BOP: depth in mm = raw * depth_scale; the CAD models are in mm too.
        depth = api::load_depth(depth_path, bop_depth_scale(cams, im, scene_dir));
        NEMO_CHECK(depth->height == image.size(0) && depth->width == image.size(1), depth_path,
                   ": depth and colour image differ in size");
    }
    r_.progress("scene " + std::to_string(scene) + " image " + std::to_string(im) + " (" + std::to_string(ii + 1) +
                "/" + std::to_string(images_.size()) + ")");
    std::vector<std::string> rows;
    std::vector<nlohmann::json> dets;
    BopImageResult out;
    for (const BopTarget& t : images_[ii].second)
        bop_target(t, rgb, image, depth, K, *model_, nemos_.at(t.obj), base_, dp_, force_, rows, dets, out.fails);
    // BOP19: every estimate of an image carries the same time, the image's whole run.
    const double seconds = w.seconds();
    char tbuf[32];
    std::snprintf(tbuf, sizeof tbuf, "%.6f\n", seconds);
    for (const std::string& row : rows) out.csv += row + tbuf;
    for (auto& d : dets) {
        d["time"] = seconds;
        out.dets.push_back(std::move(d));
    }
    return out;
}

std::string BopJob::write(const std::vector<BopImageResult>& results) const {
    NEMO_CHECK(results.size() == images_.size(), "BOP results: ", results.size(), " images' results for ",
               images_.size(), " images");
    std::string csv = "scene_id,im_id,obj_id,score,R,t,time\n";
    nlohmann::json fails = nlohmann::json::array(), dets = nlohmann::json::array();
    for (const BopImageResult& res : results) {
        csv += res.csv;
        fails.insert(fails.end(), res.fails.begin(), res.fails.end());
        dets.insert(dets.end(), res.dets.begin(), res.dets.end());
    }
    // Each output atomically, after every image: an error before leaves none of them.
    {
        AtomicFile f(out_);
        f.write(csv.data(), csv.size());
        f.commit();
    }
    write_json(failures_path_, fails);
    if (!detections_.empty()) write_json(detections_, dets);
    const auto poses = std::count(csv.begin(), csv.end(), '\n') - 1;
    return std::to_string(poses) + " poses, " + std::to_string(fails.size()) + " failures -> " + out_;
}

int cmd_bop(int argc, char** argv) {
    const auto specs = BopJob::specs();
    Args a("bop", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo bop --dataset DIR --split SPLIT --targets FILE --nemos DIR --out X.csv "
                     "[--detections D.json] [--icp]\n\nDetection and pose for every target of a BOP "
                     "dataset. Writes the BOP19 CSV (scene_id,im_id,obj_id,score,R,t,time: R row-major "
                     "and t in mm, space-separated; time = seconds for the whole image), "
                     "X.failures.json (scene_id, im_id, obj_id, reason of each instance without a "
                     "pose) and with --detections the 2D detections (scene_id, image_id, "
                     "category_id, score, bbox [x,y,w,h], time).", specs))
        return 0;
    const Reporter r = start(a);
    const BopJob job(a, r);
    std::vector<BopImageResult> results;
    for (size_t i = 0; i < job.size(); ++i) results.push_back(job.run(i));
    r.summary("bop", job.write(results));
    return 0;
}

}  // namespace nemo::cli
