// nemo pose | detect | reconstruct | bop
#include <cmath>
#include <cstdio>
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "cli/bop_io.hpp"
#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/pictures.hpp"
#include "cli/pose_options.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "geometry/detect.hpp"
#include "geometry/icp.hpp"
#include "geometry/mesh.hpp"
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
    p.conf_threshold =
        a.get_double("conf-threshold", geometry::default_conf_threshold(conf_mode, vmin, vmax));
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

std::vector<OptionSpec> detect_options() {
    return {
        {"window-divisors", "D1,D2,..", "window sides min(H,W)/D (default 1,2 as the paper)"},
        {"stride-divisor", "N", "stride = side / N (default 3)"},
        {"batch", "N", "windows decoded per batch (default 8)"},
        {"min-area", "PX", "drop smaller components (default 1024)"},
        {"keep-border", "", "keep components that touch the image border"},
    };
}

geometry::DetectParams detect_params(const Args& a) {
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
    return dp;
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

// --depth and its companions: the depth image in metres, the ICP source and model.
struct DepthInput {
    Tensor depth;
    geometry::IcpSource source = geometry::IcpSource::nemo;
    geometry::IcpParams params;
};

std::optional<DepthInput> depth_input(const Args& a, bool have_nemo) {
    if (!a.get("depth")) {
        NEMO_CHECK(!a.get("depth-scale") && !a.get("icp-source") && !a.flag("icp-rigid"),
                   "--depth-scale, --icp-source and --icp-rigid need --depth");
        return std::nullopt;
    }
    DepthInput d;
    const std::string src = a.get("icp-source").value_or(have_nemo ? "nemo" : "pointmap");
    NEMO_CHECK(src == "nemo" || src == "pointmap", "--icp-source must be nemo or pointmap, got '", src, "'");
    NEMO_CHECK(src == "pointmap" || have_nemo,
               "--icp-source nemo needs the NeMO's points: with --outputs use --icp-source pointmap");
    d.source = src == "nemo" ? geometry::IcpSource::nemo : geometry::IcpSource::pointmap;
    d.params.estimate_scale = !a.flag("icp-rigid");
    d.depth = load_depth_png(*a.get("depth"), a.get_double("depth-scale", 0.001));
    return d;
}

nlohmann::json icp_json(const geometry::IcpResult& r, const geometry::Pose4& before) {
    nlohmann::json j = {{"ok", r.ok},
                        {"T_before", matrix_json(before)},
                        {"scale", r.scale},
                        {"inlier_rmse", r.inlier_rmse},
                        {"inliers", r.inliers},
                        {"correspondences", r.correspondences},
                        {"depth_points", r.target_points},
                        {"iterations", r.iterations}};
    if (!r.ok) j["reason"] = r.reason;
    return j;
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
            {"box", "X0,Y0,X1,Y1", "square crop box, cut from the full image then resized; without "
                                   "it, every detected instance"},
            {"json", "OUT", "where the poses go (JSON)"},
            {"picture", "PNG", "also draw the pose(s) over the image"},
            {"force", "", "use a NeMO encoded with other weights"},
            resize_option(),
            {"depth", "PNG", "16-bit depth image registered to the colour image: refine by ICP"},
            {"depth-scale", "S", "metres per depth unit (default 0.001)"},
            {"icp-source", "nemo|pointmap", "ICP source: the NeMO's surface points (default with "
                                            "--nemo) or the confident pointmap pixels"},
            {"icp-rigid", "", "rigid ICP instead of a similarity (when --nemo-scale is metric)"},
        },
        pose_options()));
    Args a("pose", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo pose [--weights W] --nemo OBJ --image IMG --intrinsics FX,FY,CX,CY "
                     "[--box X0,Y0,X1,Y1] --json OUT.json\n"
                     "       nemo pose --outputs DIR/outputs.safetensors --intrinsics ... --box ... "
                     "--json OUT.json\n\n6DoF object-to-camera pose(s) by PnP (SQPnP + RANSAC) on the "
                     "confident pixels of the decoded pointmap. The JSON holds \"poses\": one entry "
                     "per crop with \"ok\", \"T\" (4x4 row-major), \"inlier_ratio\", "
                     "\"valid_points\" and \"reason\" when not ok. With --depth each pose is "
                     "refined by robust point-to-plane ICP (\"T\" is then the refined pose, "
                     "\"icp\" holds the PnP pose, scale, inlier RMSE, iterations).", specs))
        return 0;
    const Reporter r = start(a);
    const std::string json_path = a.require("json");
    const geometry::Intrinsics K = parse_intrinsics(a);
    check_writable_parent(json_path);
    if (auto pic = a.get("picture")) check_writable_parent(*pic);
    const std::optional<DepthInput> depth = depth_input(a, !a.get("outputs"));
    nlohmann::json j;
    std::vector<geometry::PoseResult> poses;
    std::vector<geometry::DecodedMaps> maps;  // per pose, for ICP
    std::vector<geometry::Box> boxes;
    geometry::PoseParams params;
    Tensor image, nemo_points;
    std::optional<NemoObject> obj;
    if (auto outputs = a.get("outputs")) {
        NEMO_CHECK(!a.get("image") && !a.get("nemo"),
                   "--outputs works on saved maps: give no --image or --nemo with it");
        const geometry::Box box = parse_box(a, "box");
        const auto f = weights::SafeTensorsFile::open(*outputs);
        NEMO_CHECK(f.metadata("format").value_or("") == "nemo-outputs", *outputs,
                   ": not a decoder-output file (format is '",
                   f.metadata("format").value_or("none"), "')");
        const Tensor pts = f.load("pts3d", {-1, -1, -1, 3});
        const int64_t rows = pts.size(0), S = pts.size(1);
        const Tensor conf = f.load("conf", {rows, S, pts.size(2)});
        const int row = a.get_int("row", 0);
        NEMO_CHECK(row >= 0 && row < rows, "--row ", row, " out of range: ", *outputs, " has ",
                   rows, " rows");
        auto num = [&](const char* key) {
            return parse_double(f.metadata(key).value_or("nan"), *outputs + " metadata " + key);
        };
        params = pose_params(a, f.metadata("conf_mode").value_or(""),
                             f.metadata("conf_min") ? num("conf_min") : 0,
                             f.metadata("conf_max") ? num("conf_max") : 0);
        // Only ICP needs the modal mask (older output files may lack nothing else).
        maps.push_back({pts[row], conf[row], depth ? f.load("mask", {rows, S, S})[row] : Tensor(), Tensor()});
        boxes.push_back(box);
        poses.push_back(geometry::estimate_pose(pts[row], conf[row], box, K, params));
    } else {
        const std::string image_path = a.require("image");
        std::optional<geometry::Box> box;
        if (a.get("box")) box = parse_box(a, "box");
        const RgbImage rgb = load_image(image_path);
        image = image_to_tensor(rgb);
        if (depth)
            NEMO_CHECK(depth->depth.size(0) == image.size(0) && depth->depth.size(1) == image.size(1),
                       "--depth ", *a.get("depth"), " is ", depth->depth.size(1), " x ", depth->depth.size(0),
                       " pixels, the image ", image.size(1), " x ", image.size(0),
                       ": the depth must be registered to the colour image");
        obj = load_nemo(a.require("nemo"));
        nemo_points = obj->surface_points;
        const Model m = load_model(a, r);
        const auto& cm = m.config().dpt_conf_mode;
        params = pose_params(a, cm.name, cm.vmin, cm.vmax);
        const geometry::DecodeFn decode = decoder_for(m, *obj, a.flag("force"));
        if (box) {
            boxes.push_back(*box);
            maps.push_back(decode({box_crop(rgb, *box, official_resize(a), m.image_size())})[0]);
            poses.push_back(geometry::estimate_pose(maps[0].pts3d, maps[0].conf, *box, K, params));
        } else {
            r.progress("no --box: detecting instances first");
            const auto det = geometry::detect(image, decode, {}, [&](int done, int total) {
                r.progress("  windows decoded: " + std::to_string(done) + "/" + std::to_string(total));
            });
            std::vector<geometry::Instance> inst = det.instances;
            for (const auto& i : inst)
                boxes.push_back(geometry::square_box_around(i.box, int(image.size(1)), int(image.size(0))));
            poses = geometry::instance_poses(image, inst, decode, K, params, 8, &maps);
        }
        j["model_fingerprint"] = m.identity();
    }
    nlohmann::json jp = nlohmann::json::array();
    int refined = 0;
    for (size_t i = 0; i < poses.size(); ++i) {
        nlohmann::json e = pose_json(poses[i]);
        if (depth) {
            const geometry::IcpResult icp = geometry::refine_crop_pose(
                poses[i], maps[i], boxes[i], K, depth->depth, depth->source, nemo_points, params, depth->params);
            e["icp"] = icp_json(icp, poses[i].T);
            if (icp.ok) {
                poses[i].T = icp.T;
                e["T"] = matrix_json(icp.T);
                ++refined;
            }
        }
        jp.push_back(e);
    }
    nlohmann::json jb = nlohmann::json::array();
    for (const auto& b : boxes) jb.push_back({b.x0, b.y0, b.x1, b.y1});
    j["boxes"] = jb;
    if (auto pic = a.get("picture"); pic && obj) {
        RgbImage img = to_rgb8(image);
        std::array<double, 3> lo, hi;
        nemo_bounds(*obj, params.nemo_scale, lo, hi);
        const double axis = 0.5 * std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
        for (const auto& p : poses)
            if (p.ok) draw_pose(img, p.T, K, axis, lo, hi);
        draw_boxes(img, boxes, {});
        save_png(*pic, img);
    }
    j["poses"] = jp;
    j["intrinsics"] = {K.fx, K.fy, K.cx, K.cy};
    j["timings"] = {{"total_s", r.total.seconds()}};
    write_json(json_path, j);
    r.summary("pose", pose_summary(poses) + (depth ? ", " + std::to_string(refined) + " refined by ICP" : "") +
                          " -> " + json_path);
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
            {"force", "", "use a NeMO encoded with other weights"},
        },
        concat(detect_options(), pose_options())));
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
    const geometry::DetectParams dp = detect_params(a);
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
                        {"model_fingerprint", m.identity()},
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
            resize_option(),
        },
        pose_options()));
    Args a("reconstruct", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo reconstruct [--weights W] --nemo OBJ --out PLY [--intrinsics "
                     "FX,FY,CX,CY --json OUT] IMAGE...\n\nDecodes each view (its centre square, cut as "
                     "the official loaders cut a camera frame; --resize model: as the model's "
                     "own transform crops it) and fuses the confident pointmap pixels, coloured by "
                     "the image, into one point cloud in NeMO coordinates.", specs))
        return 0;
    const Reporter r = start(a);
    const std::string out = a.require("out");
    NEMO_CHECK(!a.positionals().empty(), "no view images given (see nemo reconstruct --help)");
    NEMO_CHECK(!a.get("json") || a.get("intrinsics"), "--json needs --intrinsics (view poses)");
    check_writable_parent(out);
    if (auto jp = a.get("json")) check_writable_parent(*jp);
    const bool official = official_resize(a);
    const std::vector<RgbImage> files = load_rgb(a.positionals());
    const NemoObject obj = load_nemo(a.require("nemo"));
    const Model m = load_model(a, r);
    const auto& cm = m.config().dpt_conf_mode;
    const auto params = pose_params(a, cm.name, cm.vmin, cm.vmax);
    // A view needs an undistorted square crop: the centre square, as the official loaders
    // cut a camera frame, or (--resize model) the model's own resize and crop.
    std::vector<Tensor> images;
    std::vector<geometry::Box> boxes;
    for (const RgbImage& f : files) {
        images.push_back(image_to_tensor(official ? frame_input(f, m.image_size()) : f));
        boxes.push_back(official ? centre_square(f.height, f.width)
                                 : center_crop_box(f.height, f.width, m.image_size()));
    }
    // Without intrinsics the views still give points; their poses are not reported.
    const geometry::Intrinsics K =
        a.get("intrinsics") ? parse_intrinsics(a) : geometry::Intrinsics{1, 1, 0, 0};
    r.progress("decoding " + std::to_string(images.size()) + " view(s)");
    const DecodedMaps maps = m.decode(obj, images, a.flag("force"));
    std::vector<geometry::ReconstructView> views;
    for (size_t i = 0; i < images.size(); ++i)
        views.push_back({crop_maps(maps, int64_t(i)), visible_crop(images[i], m.image_size()), boxes[i], K});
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

geometry::MeshToNemo mesh_frame(const Similarity& s) {
    geometry::MeshToNemo m;
    m.scale = s.scale;
    for (int i = 0; i < 9; ++i) m.R[size_t(i)] = s.rotation[size_t(i)];
    for (int i = 0; i < 3; ++i) m.t[size_t(i)] = s.translation[size_t(i)];
    return m;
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
void bop_target(const BopTarget& t, const Tensor& image, const std::optional<Tensor>& depth,
                const geometry::Intrinsics& K, const Model& m, const NemoObject& obj,
                const geometry::PoseParams& base, const geometry::DetectParams& dp, bool force,
                std::vector<std::string>& rows, std::vector<nlohmann::json>& dets, nlohmann::json& fails) {
    const geometry::MeshToNemo frame = mesh_frame(*obj.mesh_to_nemo);
    geometry::PoseParams params = base;
    params.nemo_scale = 1 / frame.scale;  // PnP in mesh units (mm for BOP models)
    const auto decode = decoder_for(m, obj, force);
    std::vector<geometry::Instance> inst = geometry::detect(image, decode, dp).instances;
    for (const auto& in : inst)
        dets.push_back({{"scene_id", t.scene}, {"image_id", t.image}, {"category_id", t.obj}, {"score", in.score},
                        {"bbox", {in.box.x0, in.box.y0, in.box.width(), in.box.height()}}});
    const auto fail_entry = [&](const std::string& reason) {
        fails.push_back({{"scene_id", t.scene}, {"im_id", t.image}, {"obj_id", t.obj}, {"reason", reason}});
    };
    const int found = int(inst.size());
    if (found > t.count) inst.resize(size_t(t.count));  // by descending score
    std::vector<geometry::DecodedMaps> maps;
    const auto poses = geometry::instance_poses(image, inst, decode, K, params, dp.batch_size, &maps);
    geometry::IcpParams icp_params;
    icp_params.estimate_scale = false;  // the CAD model's size is metric
    for (size_t i = 0; i < poses.size(); ++i) {
        if (!poses[i].ok) {
            fail_entry("pose: " + poses[i].reason);
            continue;
        }
        geometry::Pose4 T = poses[i].T;
        if (depth) {
            const auto box = geometry::square_box_around(inst[i].box, int(image.size(1)), int(image.size(0)));
            const auto icp = geometry::refine_crop_pose(poses[i], maps[i], box, K, *depth, geometry::IcpSource::nemo,
                                                        obj.surface_points, params, icp_params);
            if (icp.ok) T = icp.T;
        }
        const geometry::Pose4 P = geometry::mesh_pose(T, frame);
        char row[512];
        std::snprintf(row, sizeof row, "%d,%d,%d,%.6g,%.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g,%.6f %.6f %.6f,",
                      t.scene, t.image, t.obj, inst[i].score, P[0], P[1], P[2], P[4], P[5], P[6], P[8], P[9], P[10],
                      P[3], P[7], P[11]);
        rows.push_back(row);
    }
    for (int k = found; k < t.count; ++k)
        fail_entry("not detected (" + std::to_string(found) + " of " + std::to_string(t.count) + " instances found)");
}

}  // namespace

int cmd_bop(int argc, char** argv) {
    const auto specs = with_common(concat(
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
    const std::string root = a.require("dataset"), split = a.require("split"), out = a.require("out");
    NEMO_CHECK(out.size() > 4 && out.substr(out.size() - 4) == ".csv", "--out must end in .csv, got '", out, "'");
    const std::string failures_path = out.substr(0, out.size() - 4) + ".failures.json";
    check_writable_parent(out);
    if (auto d = a.get("detections")) check_writable_parent(*d);
    NEMO_CHECK(!a.get("nemo-scale"), "nemo bop takes the scale from each NeMO's mesh_to_nemo: no --nemo-scale");
    const geometry::DetectParams dp = detect_params(a);
    const std::vector<BopTarget> targets = read_targets(a.require("targets"));
    const nlohmann::json info = read_json_file(root + "/models/models_info.json", "BOP models info");
    std::map<int, NemoObject> nemos;
    for (const BopTarget& t : targets) {
        NEMO_CHECK(info.contains(std::to_string(t.obj)), "targets name object ", t.obj, ", which ", root,
                   "/models/models_info.json does not list");
        if (nemos.count(t.obj)) continue;
        const std::string p = a.require("nemos") + "/obj_" + six(t.obj) + ".nemo";
        NEMO_CHECK(std::filesystem::exists(p), "no NeMO for object ", t.obj, ": ", p, " does not exist");
        NemoObject o = load_nemo(p);
        NEMO_CHECK(o.mesh_to_nemo, p, " has no mesh_to_nemo: encode it with --mesh and --anchor-pose "
                                      "so that poses are in the model's frame");
        nemos.emplace(t.obj, std::move(o));
    }
    const Model m = load_model(a, r);
    const auto& cm = m.config().dpt_conf_mode;
    const geometry::PoseParams base = pose_params(a, cm.name, cm.vmin, cm.vmax);

    // Images in the targets' order, each with its targets.
    std::vector<std::pair<std::pair<int, int>, std::vector<BopTarget>>> images;
    for (const BopTarget& t : targets) {
        auto it = std::find_if(images.begin(), images.end(),
                               [&](const auto& e) { return e.first == std::make_pair(t.scene, t.image); });
        if (it == images.end()) images.push_back({{t.scene, t.image}, {t}});
        else it->second.push_back(t);
    }
    std::map<int, nlohmann::json> cameras;
    std::string csv = "scene_id,im_id,obj_id,score,R,t,time\n";
    nlohmann::json fails = nlohmann::json::array(), dets = nlohmann::json::array();
    int poses_written = 0;
    for (size_t ii = 0; ii < images.size(); ++ii) {
        const auto [scene, im] = images[ii].first;
        Stopwatch w;
        const std::string scene_dir = root + "/" + split + "/" + six(scene);
        if (!cameras.count(scene)) cameras[scene] = read_json_file(scene_dir + "/scene_camera.json", "BOP scene camera");
        const nlohmann::json& cams = cameras[scene];
        const geometry::Intrinsics K = bop_intrinsics(cams, im, scene_dir);
        const Tensor image = load_images({bop_image(scene_dir, im)})[0];
        std::optional<Tensor> depth;
        const std::string depth_path = scene_dir + "/depth/" + six(im) + ".png";
        if (a.flag("icp") && !std::filesystem::exists(depth_path))
            r.progress("  no " + depth_path + ": this image's poses are not refined");
        else if (a.flag("icp")) {
            // BOP: depth in mm = raw * depth_scale; the CAD models are in mm too.
            depth = load_depth_png(depth_path, bop_depth_scale(cams, im, scene_dir));
            NEMO_CHECK(depth->size(0) == image.size(0) && depth->size(1) == image.size(1), depth_path,
                       ": depth and colour image differ in size");
        }
        r.progress("scene " + std::to_string(scene) + " image " + std::to_string(im) + " (" +
                   std::to_string(ii + 1) + "/" + std::to_string(images.size()) + ")");
        std::vector<std::string> rows;
        std::vector<nlohmann::json> image_dets;
        for (const BopTarget& t : images[ii].second)
            bop_target(t, image, depth, K, m, nemos.at(t.obj), base, dp, a.flag("force"), rows, image_dets, fails);
        // BOP19: every estimate of an image carries the same time, the image's whole run.
        const double seconds = w.seconds();
        char tbuf[32];
        std::snprintf(tbuf, sizeof tbuf, "%.6f\n", seconds);
        for (const std::string& row : rows) csv += row + tbuf;
        poses_written += int(rows.size());
        for (auto& d : image_dets) {
            d["time"] = seconds;
            dets.push_back(d);
        }
    }
    // All outputs at the end, each atomically: an error above leaves none of them.
    {
        AtomicFile f(out);
        f.write(csv.data(), csv.size());
        f.commit();
    }
    write_json(failures_path, fails);
    if (auto d = a.get("detections")) write_json(*d, dets);
    r.summary("bop", std::to_string(poses_written) + " poses, " + std::to_string(fails.size()) +
                         " failures -> " + out);
    return 0;
}

}  // namespace nemo::cli
