// nemo pose | detect | reconstruct
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/pictures.hpp"
#include "cli/pose_options.hpp"
#include "core/error.hpp"
#include "geometry/detect.hpp"
#include "geometry/reconstruct.hpp"
#include "weights/safetensors.hpp"

namespace nemo::cli {

std::vector<OptionSpec> pose_options() {
    return {
        {"conf-threshold", "X", "keep pixels with conf > X (default: 1.2 for the tanh,1,2 conf "
                                "mode as in the published demo, else 0.1 as in the paper)"},
        {"min-points", "N", "confident pixels needed (default 256)"},
        {"ransac-iterations", "N", "RANSAC iterations (default 500)"},
        {"reprojection-error", "PX", "RANSAC inlier threshold in pixels (default 6)"},
        {"min-inlier-ratio", "R", "reject poses with fewer inliers (default 0.3)"},
        {"nemo-scale", "S", "NeMO units -> metric units of the result (default 1)"},
    };
}

std::vector<OptionSpec> concat(std::vector<OptionSpec> a, const std::vector<OptionSpec>& b) {
    a.insert(a.end(), b.begin(), b.end());
    return a;
}

geometry::PoseParams pose_params(const Args& a, const std::string& conf_mode, double vmin,
                                 double vmax) {
    geometry::PoseParams p;
    const bool demo_mode = conf_mode == "tanh" && vmin == 1.0 && vmax == 2.0;
    p.conf_threshold = a.get_double("conf-threshold", demo_mode ? 1.2 : 0.1);
    p.min_points = a.get_int("min-points", p.min_points);
    p.ransac_iterations = a.get_int("ransac-iterations", p.ransac_iterations);
    p.reprojection_error = a.get_double("reprojection-error", p.reprojection_error);
    p.min_inlier_ratio = a.get_double("min-inlier-ratio", p.min_inlier_ratio);
    p.nemo_scale = a.get_double("nemo-scale", p.nemo_scale);
    NEMO_CHECK(p.min_points >= 6 && p.ransac_iterations >= 1 && p.reprojection_error > 0 &&
                   p.min_inlier_ratio >= 0 && p.min_inlier_ratio <= 1 && p.nemo_scale > 0,
               "pose parameters out of range (min-points >= 6, iterations >= 1, reprojection "
               "error > 0, 0 <= inlier ratio <= 1, nemo scale > 0)");
    return p;
}

namespace {

geometry::DecodeFn decoder_for(const Model& m, const NemoObject& obj, bool force) {
    return [&m, &obj, force](const std::vector<Tensor>& crops) {
        const DecodedMaps maps = m.decode(obj, crops, force);
        std::vector<geometry::DecodedMaps> out;
        for (int64_t i = 0; i < int64_t(crops.size()); ++i) out.push_back(crop_maps(maps, i));
        return out;
    };
}

std::string pose_summary(const std::vector<geometry::PoseResult>& poses) {
    int ok = 0;
    for (const auto& p : poses) ok += p.ok;
    return std::to_string(ok) + "/" + std::to_string(poses.size()) + " poses found";
}

}  // namespace

int cmd_pose(int argc, char** argv) {
    const auto specs = with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"nemo", "OBJ", "the NeMO file"},
            {"image", "IMG", "the camera image"},
            {"outputs", "FILE", "instead of a model: PnP on saved decoder maps (row --row)"},
            {"row", "K", "with --outputs: which query row (default 0)"},
            {"intrinsics", "FX,FY,CX,CY", "camera intrinsics of the image, pixels"},
            {"box", "X0,Y0,X1,Y1", "square crop box; without it, every detected instance"},
            {"json", "OUT", "where the poses go (JSON)"},
            {"picture", "PNG", "also draw the pose(s) over the image"},
            {"force", "", "use a NeMO encoded with other weights"},
        },
        pose_options()));
    Args a("pose", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo pose [--weights W] --nemo OBJ --image IMG --intrinsics FX,FY,CX,CY "
                     "[--box X0,Y0,X1,Y1] --json OUT.json\n"
                     "       nemo pose --outputs DIR/outputs.safetensors --intrinsics ... --box ... "
                     "--json OUT.json\n\n6DoF object-to-camera pose(s) by PnP (SQPnP + RANSAC) on the "
                     "confident pixels of the decoded pointmap. The JSON holds \"poses\": one entry "
                     "per crop with \"ok\", \"T\" (4x4 row-major), \"inlier_ratio\", "
                     "\"valid_points\" and \"reason\" when not ok.", specs))
        return 0;
    const Reporter r = start(a);
    const std::string json_path = a.require("json");
    const geometry::Intrinsics K = parse_intrinsics(a);
    check_writable_parent(json_path);
    if (auto pic = a.get("picture")) check_writable_parent(*pic);
    nlohmann::json j;
    std::vector<geometry::PoseResult> poses;
    if (auto outputs = a.get("outputs")) {
        NEMO_CHECK(!a.get("image") && !a.get("nemo"),
                   "--outputs works on saved maps: give no --image or --nemo with it");
        const geometry::Box box = parse_box(a, "box");
        const auto f = weights::SafeTensorsFile::open(*outputs);
        NEMO_CHECK(f.metadata("format").value_or("") == "nemo-outputs", *outputs,
                   ": not a decoder-output file (format is '",
                   f.metadata("format").value_or("none"), "')");
        const Tensor pts = f.load("pts3d", {-1, -1, -1, 3});
        const Tensor conf = f.load("conf", {pts.size(0), pts.size(1), pts.size(2)});
        const int row = a.get_int("row", 0);
        NEMO_CHECK(row >= 0 && row < pts.size(0), "--row ", row, " out of range: ", *outputs,
                   " has ", pts.size(0), " rows");
        auto num = [&](const char* key) {
            return parse_double(f.metadata(key).value_or("nan"), *outputs + " metadata " + key);
        };
        const auto params = pose_params(a, f.metadata("conf_mode").value_or(""),
                                        f.metadata("conf_min") ? num("conf_min") : 0,
                                        f.metadata("conf_max") ? num("conf_max") : 0);
        poses.push_back(geometry::estimate_pose(pts[row], conf[row], box, K, params));
        j["boxes"] = {{box.x0, box.y0, box.x1, box.y1}};
    } else {
        const std::string image_path = a.require("image");
        std::optional<geometry::Box> box;
        if (a.get("box")) box = parse_box(a, "box");
        const Tensor image = load_images({image_path})[0];
        const NemoObject obj = load_nemo(a.require("nemo"));
        const Model m = load_model(a, r);
        const auto& cm = m.config().dpt_conf_mode;
        const auto params = pose_params(a, cm.name, cm.vmin, cm.vmax);
        const geometry::DecodeFn decode = decoder_for(m, obj, a.flag("force"));
        std::vector<geometry::Box> boxes;
        if (box) {
            boxes.push_back(*box);
            const auto& b = *box;
            const Tensor crop = geometry::crop_square(image, int(std::floor(b.x0)),
                                                      int(std::floor(b.y0)), int(std::lround(b.width())));
            const geometry::DecodedMaps maps = decode({crop})[0];
            poses.push_back(geometry::estimate_pose(maps.pts3d, maps.conf, b, K, params));
        } else {
            r.progress("no --box: detecting instances first");
            const auto det = geometry::detect(image, decode, {}, [&](int done, int total) {
                r.progress("  windows decoded: " + std::to_string(done) + "/" + std::to_string(total));
            });
            std::vector<geometry::Instance> inst = det.instances;
            for (const auto& i : inst)
                boxes.push_back(geometry::square_box_around(i.box, int(image.size(1)), int(image.size(0))));
            poses = geometry::instance_poses(image, inst, decode, K, params);
        }
        nlohmann::json jb = nlohmann::json::array();
        for (const auto& b : boxes) jb.push_back({b.x0, b.y0, b.x1, b.y1});
        j["boxes"] = jb;
        j["model_fingerprint"] = m.fingerprint();
        if (auto pic = a.get("picture")) {
            RgbImage img = to_rgb8(image);
            std::array<double, 3> lo, hi;
            nemo_bounds(obj, params.nemo_scale, lo, hi);
            const double axis = 0.5 * std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
            for (const auto& p : poses)
                if (p.ok) draw_pose(img, p.T, K, axis, lo, hi);
            draw_boxes(img, boxes, {});
            save_png(*pic, img);
        }
    }
    nlohmann::json jp = nlohmann::json::array();
    for (const auto& p : poses) jp.push_back(pose_json(p));
    j["poses"] = jp;
    j["intrinsics"] = {K.fx, K.fy, K.cx, K.cy};
    j["timings"] = {{"total_s", r.total.seconds()}};
    write_json(json_path, j);
    r.summary("pose", pose_summary(poses) + " -> " + json_path);
    return 0;
}

int cmd_detect(int argc, char** argv) {
    const auto specs = with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"nemo", "OBJ", "the NeMO file"},
            {"image", "IMG", "the image to search"},
            {"out-dir", "DIR", "where detections.json and the pictures go"},
            {"intrinsics", "FX,FY,CX,CY", "also estimate each instance's pose"},
            {"window-divisors", "D1,D2,..", "window sides min(H,W)/D (default 1,2 as the paper)"},
            {"stride-divisor", "N", "stride = side / N (default 3)"},
            {"batch", "N", "windows decoded per batch (default 8)"},
            {"min-area", "PX", "drop smaller components (default 1024)"},
            {"keep-border", "", "keep components that touch the image border"},
            {"force", "", "use a NeMO encoded with other weights"},
        },
        pose_options()));
    Args a("detect", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo detect [--weights W] --nemo OBJ --image IMG --out-dir DIR\n\n"
                     "Finds every instance of the NeMO's object with sliding windows: "
                     "DIR/detections.json (boxes, scores, areas, poses with --intrinsics), "
                     "DIR/detections.png, DIR/masks.png (red amodal, green modal), "
                     "DIR/instanceK_amodal.png.", specs))
        return 0;
    const Reporter r = start(a);
    const std::string dir = a.require("out-dir");
    const Tensor image = load_images({a.require("image")})[0];
    const NemoObject obj = load_nemo(a.require("nemo"));
    geometry::DetectParams dp;
    if (auto d = a.get("window-divisors")) {
        dp.window_divisors.clear();
        std::stringstream ss(*d);
        std::string item;
        while (std::getline(ss, item, ','))
            dp.window_divisors.push_back(parse_int(item, "--window-divisors"));
        for (int v : dp.window_divisors)
            NEMO_CHECK(v >= 1, "--window-divisors must be positive integers, got '", *d, "'");
        NEMO_CHECK(!dp.window_divisors.empty(), "--window-divisors is empty");
    }
    dp.stride_divisor = a.get_int("stride-divisor", dp.stride_divisor);
    dp.batch_size = a.get_int("batch", dp.batch_size);
    dp.min_area = a.get_int("min-area", dp.min_area);
    dp.drop_border = !a.flag("keep-border");
    NEMO_CHECK(dp.stride_divisor >= 1 && dp.batch_size >= 1 && dp.min_area >= 0,
               "--stride-divisor and --batch must be >= 1, --min-area >= 0");
    std::optional<geometry::Intrinsics> K;
    if (a.get("intrinsics")) K = parse_intrinsics(a);
    const Model m = load_model(a, r);
    make_dir(dir);
    const auto decode = decoder_for(m, obj, a.flag("force"));
    const auto windows = geometry::window_layout(int(image.size(0)), int(image.size(1)), dp);
    r.progress("decoding " + std::to_string(windows.size()) + " windows");
    Stopwatch w;
    const geometry::Detection det = geometry::detect(image, decode, dp, [&](int done, int total) {
        r.progress("  windows decoded: " + std::to_string(done) + "/" + std::to_string(total));
    });
    const double detect_s = w.seconds();
    std::vector<geometry::PoseResult> poses;
    if (K) {
        const auto& cm = m.config().dpt_conf_mode;
        poses = geometry::instance_poses(image, det.instances, decode, *K,
                                         pose_params(a, cm.name, cm.vmin, cm.vmax), dp.batch_size);
    }
    nlohmann::json ji = nlohmann::json::array();
    std::vector<geometry::Box> boxes;
    std::vector<double> scores;
    for (size_t i = 0; i < det.instances.size(); ++i) {
        const auto& in = det.instances[i];
        nlohmann::json e = {{"box", {in.box.x0, in.box.y0, in.box.x1, in.box.y1}},
                            {"score", in.score},
                            {"area", in.area}};
        if (K) e["pose"] = pose_json(poses[i]);
        ji.push_back(e);
        boxes.push_back(in.box);
        scores.push_back(in.score);
        std::vector<uint8_t> m8(size_t(in.amodal.numel()));
        for (int64_t p = 0; p < in.amodal.numel(); ++p) m8[p] = in.amodal.data()[p] > 0.5f ? 255 : 0;
        write_png(dir + "/instance" + std::to_string(i) + "_amodal.png", int(image.size(1)),
                  int(image.size(0)), 1, m8.data());
    }
    RgbImage pic = to_rgb8(image);
    draw_boxes(pic, boxes, scores);
    save_png(dir + "/detections.png", pic);
    save_png(dir + "/masks.png", mask_overlay(image, det.modal_mask, det.amodal_mask));
    nlohmann::json j = {{"image", a.require("image")},
                        {"instances", ji},
                        {"windows", windows.size()},
                        {"model_fingerprint", m.fingerprint()},
                        {"timings", {{"detect_s", detect_s}, {"total_s", r.total.seconds()}}}};
    write_json(dir + "/detections.json", j);
    r.summary("detect", std::to_string(det.instances.size()) + " instance(s) -> " + dir);
    return 0;
}

int cmd_reconstruct(int argc, char** argv) {
    const auto specs = with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"nemo", "OBJ", "the NeMO file"},
            {"out", "PLY", "the fused point cloud"},
            {"ascii", "", "ASCII PLY instead of binary"},
            {"intrinsics", "FX,FY,CX,CY", "camera intrinsics of the views (for their poses)"},
            {"json", "OUT", "with --intrinsics: each view's camera pose"},
            {"force", "", "use a NeMO encoded with other weights"},
        },
        pose_options()));
    Args a("reconstruct", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo reconstruct [--weights W] --nemo OBJ --out PLY [--intrinsics "
                     "FX,FY,CX,CY --json OUT] IMAGE...\n\nDecodes each view (its centre square, as "
                     "preprocessing crops it) and fuses the confident pointmap pixels, coloured by "
                     "the image, into one point cloud in NeMO coordinates.", specs))
        return 0;
    const Reporter r = start(a);
    const std::string out = a.require("out");
    NEMO_CHECK(!a.positionals().empty(), "no view images given (see nemo reconstruct --help)");
    NEMO_CHECK(!a.get("json") || a.get("intrinsics"), "--json needs --intrinsics (view poses)");
    check_writable_parent(out);
    if (auto jp = a.get("json")) check_writable_parent(*jp);
    const std::vector<Tensor> images = load_images(a.positionals());
    const NemoObject obj = load_nemo(a.require("nemo"));
    const Model m = load_model(a, r);
    const auto& cm = m.config().dpt_conf_mode;
    const auto params = pose_params(a, cm.name, cm.vmin, cm.vmax);
    // Without intrinsics the views still give points; their poses are not reported.
    const geometry::Intrinsics K =
        a.get("intrinsics") ? parse_intrinsics(a) : geometry::Intrinsics{1, 1, 0, 0};
    r.progress("decoding " + std::to_string(images.size()) + " view(s)");
    const DecodedMaps maps = m.decode(obj, images, a.flag("force"));
    std::vector<geometry::ReconstructView> views;
    for (size_t i = 0; i < images.size(); ++i)
        views.push_back({crop_maps(maps, int64_t(i)), visible_crop(images[i], m.image_size()),
                         center_crop_box(images[i].size(0), images[i].size(1), m.image_size()), K});
    const geometry::Reconstruction rec = geometry::reconstruct(views, params);
    geometry::write_ply(out, rec.cloud,
                        a.flag("ascii") ? geometry::PlyFormat::ascii
                                        : geometry::PlyFormat::binary_little_endian);
    if (auto jp = a.get("json")) {
        nlohmann::json v = nlohmann::json::array();
        for (size_t i = 0; i < rec.views.size(); ++i) {
            nlohmann::json e = pose_json(rec.views[i].pose);
            e["image"] = a.positionals()[i];
            e["points"] = rec.views[i].points;
            v.push_back(e);
        }
        write_json(*jp, {{"views", v}, {"cloud", out}, {"points", rec.cloud.size()}});
    }
    r.summary("reconstruct", std::to_string(rec.cloud.size()) + " points -> " + out);
    return 0;
}

}  // namespace nemo::cli
