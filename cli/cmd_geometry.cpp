// nemo pose | detect | reconstruct: clients of the public API (nemo/nemo.hpp) and the CLI's
// own helpers (options, images, pictures, JSON).
#include <algorithm>
#include <nlohmann/json.hpp>
#include <optional>

#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/pictures.hpp"
#include "cli/pose_options.hpp"

namespace nemo::cli {

namespace {

std::string pose_summary(const std::vector<api::Pose>& poses) {
    int ok = 0;
    for (const auto& p : poses) ok += p.ok;
    return std::to_string(ok) + "/" + std::to_string(poses.size()) + " poses found";
}

// Detection progress lines, from the API's callback.
void progress_line(int done, int total, void* reporter) {
    static_cast<const Reporter*>(reporter)->progress("  windows decoded: " + std::to_string(done) + "/" +
                                                     std::to_string(total));
}

api::Image image_view(const Tensor& t) { return api_images({t})[0]; }

// What nemo pose found: a pose per crop, the decoded rows they were found on (for ICP).
struct PoseRun {
    std::vector<api::Pose> poses;
    api::Outputs maps;
    std::vector<int64_t> rows;  // pose i's row of maps
    std::vector<api::Box> boxes;
    api::PoseParams params;
    Tensor image;               // with --image
    std::optional<api::Nemo> obj;
    std::string fingerprint;    // the model's, with --image
};

// --outputs: PnP on row --row of saved maps.
void poses_of_outputs(const Args& a, const api::Intrinsics& K, PoseRun& run) {
    const std::string outputs = *a.get("outputs");
    NEMO_CHECK(!a.get("image") && !a.get("nemo"), "--outputs works on saved maps: give no --image or --nemo with it");
    const api::Box box = parse_box(a, "box");
    run.maps = api::Outputs::load(outputs);
    const int row = a.get_int("row", 0);
    NEMO_CHECK(row >= 0 && row < run.maps.rows(), "--row ", row, " out of range: ", outputs, " has ",
               run.maps.rows(), " rows");
    run.params = pose_params(a, run.maps.pose_params());
    run.rows.push_back(row);
    run.boxes.push_back(box);
    run.poses.push_back(run.maps.pose(row, box, K, run.params));
}

// --image: decode the --box crop, or every detected instance, and PnP on each.
void poses_of_image(const Args& a, const api::Intrinsics& K, const std::optional<api::DepthImage>& depth,
                    const Reporter& r, PoseRun& run) {
    std::optional<api::Box> box;
    if (a.get("box")) box = parse_box(a, "box");
    const RgbImage rgb = load_rgb({a.require("image")})[0];
    run.image = image_to_tensor(rgb);
    const int64_t H = run.image.size(0), W = run.image.size(1);
    if (depth)
        NEMO_CHECK(depth->height == H && depth->width == W, "--depth ", *a.get("depth"), " is ", depth->width, " x ",
                   depth->height, " pixels, the image ", W, " x ", H,
                   ": the depth must be registered to the colour image");
    run.obj = api::Nemo::load(a.require("nemo"));
    const api::Model& m = open_model(a, r);
    run.params = pose_params(a, m.pose_params());
    const bool force = a.flag("force");
    if (box) {
        const Tensor crop = box_crop(rgb, *box, official_resize(a), m.info().image_size);
        run.maps = m.decode(*run.obj, api_images({crop}), api::DecodeOptions::forced(force));
        run.rows.push_back(0);
        run.boxes.push_back(*box);
        run.poses.push_back(run.maps.pose(0, *box, K, run.params));
    } else {
        r.progress("no --box: detecting instances first");
        api::DetectParams dp;
        dp.progress = progress_line;
        dp.user = const_cast<Reporter*>(&r);
        const api::Detection det = m.detect(*run.obj, image_view(run.image), dp, force);
        for (size_t i = 0; i < det.size(); ++i) {
            run.boxes.push_back(det.instance(i).pose_box);
            run.rows.push_back(int64_t(i));
        }
        run.poses = m.detection_poses(*run.obj, image_view(run.image), det, K, run.params, force, &run.maps);
    }
    run.fingerprint = m.info().identity;
}

// The poses' JSON entries; with depth each pose refined by ICP ("T" the refined pose,
// "icp" its figures and the PnP pose), counted in `refined`.
nlohmann::json poses_json(PoseRun& run, const api::Intrinsics& K, const std::optional<api::DepthImage>& depth,
                          const std::optional<api::IcpParams>& icp, int& refined) {
    nlohmann::json jp = nlohmann::json::array();
    for (size_t i = 0; i < run.poses.size(); ++i) {
        api::Pose& pose = run.poses[i];
        nlohmann::json e = pose_json(pose);
        if (depth) {
            const api::IcpResult r = run.maps.refine_pose(run.rows[i], run.boxes[i], K, pose, depth->depth(),
                                                          run.obj ? run.obj->get() : nullptr, run.params, *icp);
            e["icp"] = icp_json(r);
            e["icp"]["T_before"] = matrix_json(pose.T);
            if (r.ok) {
                std::copy(r.T, r.T + 16, pose.T);
                e["T"] = matrix_json(r.T);
                ++refined;
            }
        }
        jp.push_back(e);
    }
    return jp;
}

// --picture: the poses' axes and 3D boxes and the crop boxes over the image.
void pose_picture(const std::string& path, const PoseRun& run, const api::Intrinsics& K) {
    RgbImage img = to_rgb8(run.image);
    std::array<double, 3> lo, hi;
    nemo_bounds(*run.obj, run.params.nemo_scale, lo, hi);
    const double axis = 0.5 * std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]});
    for (const auto& p : run.poses)
        if (p.ok) draw_pose(img, p.T, K, axis, lo, hi);
    draw_boxes(img, run.boxes, {});
    save_png(path, img);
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
        },
        concat(depth_options("PNG", "16-bit depth image registered to the colour image: refine by ICP"),
               pose_options())));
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
    const api::Intrinsics K = parse_intrinsics(a);
    check_writable_parent(json_path);
    if (auto pic = a.get("picture")) check_writable_parent(*pic);
    const std::optional<api::IcpParams> icp = icp_params(a, !a.get("outputs"));
    std::optional<api::DepthImage> depth;
    if (icp) depth = api::load_depth(*a.get("depth"), depth_scale(a));
    PoseRun run;
    if (a.get("outputs")) poses_of_outputs(a, K, run);
    else poses_of_image(a, K, depth, r, run);
    nlohmann::json j;
    if (!run.fingerprint.empty()) j["model_fingerprint"] = run.fingerprint;
    int refined = 0;
    j["poses"] = poses_json(run, K, depth, icp, refined);
    nlohmann::json jb = nlohmann::json::array();
    for (const auto& b : run.boxes) jb.push_back(box_json(b));
    j["boxes"] = jb;
    if (auto pic = a.get("picture"); pic && run.obj) pose_picture(*pic, run, K);
    j["intrinsics"] = {K.fx, K.fy, K.cx, K.cy};
    j["timings"] = {{"total_s", r.total.seconds()}};
    write_json(json_path, j);
    r.summary("pose", pose_summary(run.poses) +
                          (depth ? ", " + std::to_string(refined) + " refined by ICP" : "") + " -> " + json_path);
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
    const api::Nemo obj = api::Nemo::load(a.require("nemo"));
    api::DetectParams dp = detect_params(a);
    std::optional<api::Intrinsics> K;
    if (a.get("intrinsics")) K = parse_intrinsics(a);
    const api::Model& m = open_model(a, r);
    make_dir(dir);
    const size_t windows = api::detect_window_count(image.size(0), image.size(1), dp);
    r.progress("decoding " + std::to_string(windows) + " windows");
    dp.progress = progress_line;
    dp.user = const_cast<Reporter*>(&r);
    Stopwatch w;
    const api::Detection det = m.detect(obj, image_view(image), dp, a.flag("force"));
    const double detect_s = w.seconds();
    std::vector<api::Pose> poses;
    if (K) poses = m.detection_poses(obj, image_view(image), det, *K, pose_params(a, m.pose_params()), a.flag("force"));
    nlohmann::json ji = nlohmann::json::array();
    std::vector<api::Box> boxes;
    std::vector<double> scores;
    for (size_t i = 0; i < det.size(); ++i) {
        const api::Instance in = det.instance(i);
        nlohmann::json e = {{"box", box_json(in.box)},
                            {"score", in.score},
                            {"area", in.area}};
        if (K) e["pose"] = pose_json(poses[i]);
        ji.push_back(e);
        boxes.push_back(in.box);
        scores.push_back(in.score);
        const int64_t n = api::numel(in.amodal);
        std::vector<uint8_t> m8(static_cast<size_t>(n));
        for (int64_t p = 0; p < n; ++p) m8[size_t(p)] = in.amodal.data[p] > 0.5f ? 255 : 0;
        write_png(dir + "/instance" + std::to_string(i) + "_amodal.png", int(image.size(1)),
                  int(image.size(0)), 1, m8.data());
    }
    RgbImage pic = to_rgb8(image);
    draw_boxes(pic, boxes, scores);
    save_png(dir + "/detections.png", pic);
    save_png(dir + "/masks.png", mask_overlay(image, tensor_of(det.map(NEMO_DETECTION_MODAL_MASK)),
                                              tensor_of(det.map(NEMO_DETECTION_AMODAL_MASK))));
    nlohmann::json j = {{"image", a.require("image")},
                        {"instances", ji},
                        {"windows", windows},
                        {"model_fingerprint", m.info().identity},
                        {"timings", {{"detect_s", detect_s}, {"total_s", r.total.seconds()}}}};
    write_json(dir + "/detections.json", j);
    r.summary("detect", std::to_string(det.size()) + " instance(s) -> " + dir);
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
    const api::Nemo obj = api::Nemo::load(a.require("nemo"));
    const api::Model& m = open_model(a, r);
    const api::PoseParams params = pose_params(a, m.pose_params());
    // A view needs an undistorted square crop: the centre square, as the official loaders
    // cut a camera frame, or (--resize model) the model's own resize and crop.
    const int64_t S = m.info().image_size;
    const std::vector<Tensor> images = frame_inputs(files, official, S);
    std::vector<api::Box> boxes;
    for (const RgbImage& f : files)
        boxes.push_back(frame_box(m, f.height, f.width, official));
    // Without intrinsics the views still give points; their poses are not reported.
    std::optional<api::Intrinsics> K;
    if (a.get("intrinsics")) K = parse_intrinsics(a);
    r.progress("decoding " + std::to_string(images.size()) + " view(s)");
    const api::Reconstruction rec =
        m.reconstruct(obj, api_images(images), boxes, K ? &*K : nullptr, &params, a.flag("force"));
    const api::Array xyz = rec.points();
    const size_t n = size_t(xyz.shape[0]);
    write_cloud(out, xyz.data, rec.colors().data(), n, a.flag("ascii"));
    if (auto jp = a.get("json")) {
        nlohmann::json v = nlohmann::json::array();
        for (size_t i = 0; i < rec.views(); ++i) {
            const api::Reconstruction::View view = rec.view(i);
            nlohmann::json e = pose_json(view.pose);
            e["image"] = a.positionals()[i];
            e["points"] = view.points;
            v.push_back(e);
        }
        write_json(*jp, {{"views", v}, {"cloud", out}, {"points", n}});
    }
    r.summary("reconstruct", std::to_string(n) + " points -> " + out);
    return 0;
}

}  // namespace nemo::cli
