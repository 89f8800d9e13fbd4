// nemo track: decode -> mask -> pose for one or more NeMOs on every frame of a video, a
// camera or an image sequence.
#include <array>
#include <atomic>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>

#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/jsonl_sink.hpp"
#include "cli/pictures.hpp"
#include "cli/pose_options.hpp"
#include "cli/video.hpp"
#include "core/error.hpp"
#include "geometry/detect.hpp"

namespace nemo::cli {
namespace {

volatile std::sig_atomic_t g_interrupted = 0;
void on_sigint(int) { g_interrupted = 1; }

// Ctrl-C stops after the current frame; a reader of --out - that goes away is seen as
// EPIPE (SIGPIPE ignored) and stops the run the same way. Both handlers are restored when
// the command ends, however it ends.
struct SignalGuard {
    void (*previous_int)(int);
    void (*previous_pipe)(int);
    SignalGuard()
        : previous_int(std::signal(SIGINT, on_sigint)), previous_pipe(std::signal(SIGPIPE, SIG_IGN)) {
        g_interrupted = 0;
    }
    ~SignalGuard() {
        std::signal(SIGINT, previous_int);
        std::signal(SIGPIPE, previous_pipe);
    }
};

const std::array<std::array<uint8_t, 3>, 6> kColours = {
    {{255, 80, 80}, {80, 200, 255}, {255, 200, 0}, {160, 255, 90}, {230, 110, 255}, {255, 150, 60}}};

// What one NeMO brings to every frame.
struct Tracked {
    std::string path, label;
    std::array<double, 3> lo{}, hi{};
    double axis = 0;
    std::optional<geometry::Box> box;  // this frame's square crop box, if any
};

double ms_since(const Stopwatch& w) { return w.seconds() * 1000.0; }

// Pixels of an S x S crop mask above 0.5, in frame pixels of the crop box.
double mask_area(const Tensor& mask, const geometry::Box& box) {
    int64_t n = 0;
    for (int64_t i = 0; i < mask.numel(); ++i) n += mask.data()[i] > 0.5f;
    const double px = box.width() / double(mask.size(0));
    return double(n) * px * px;
}

Tensor crop_of(const Tensor& frame, const geometry::Box& b) {
    return geometry::crop_square(frame, int(std::floor(b.x0)), int(std::floor(b.y0)),
                                 int(std::lround(b.width())));
}

}  // namespace

int cmd_track(int argc, char** argv) {
    const auto specs = with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"video", "FILE|DIR|GLOB", "frames from a video file, or the images of a directory or glob (name order)"},
            {"camera", "N", "frames from camera N (/dev/videoN)"},
            {"nemo", "OBJ", "a NeMO to track; repeat for several objects", true},
            {"box", "X0,Y0,X1,Y1", "fixed square crop box for every NeMO (default: the frame's centre square)"},
            {"detect", "", "find each NeMO by detection, then crop around its last box"},
            {"detect-every", "K", "with --detect: detect on every K-th frame (default 1)"},
            {"intrinsics", "FX,FY,CX,CY", "camera intrinsics of the frames, pixels"},
            {"out", "FILE.jsonl|-", "one JSON object per line and frame, appended and flushed line by line; - for stdout"},
            {"out-video", "FILE", "the annotated frames as a video (.mp4, .mov, .avi, .mkv)"},
            {"fps", "F", "frame rate of an image sequence (time stamps, --out-video; default 30)"},
            {"max-frames", "N", "stop after N frames"},
            {"force", "", "use NeMOs encoded with other weights"},
            resize_option(),
        },
        concat(detect_options(), pose_options())));
    Args a("track", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo track [--weights W] (--video FILE|DIR|GLOB | --camera N) --nemo A.nemo "
                     "[--nemo B.nemo ...] [--box X0,Y0,X1,Y1 | --detect [--detect-every K]] "
                     "--intrinsics FX,FY,CX,CY --out FILE.jsonl|- [--out-video FILE]\n\n"
                     "Every frame through decode -> mask -> pose for each NeMO. FILE.jsonl gets one "
                     "line per frame, appended and written whole as soon as the frame is done (a "
                     "reader tailing it sees whole lines only; a killed run keeps every finished "
                     "frame); --out - writes the lines to stdout and nothing else there. A line: \"frame\", \"t\" (seconds), \"latency_ms\", \"decode_ms\" and "
                     "\"objects\", per NeMO its \"box\" (null when not detected), \"mask_area\" and "
                     "\"amodal_area\" (frame pixels), \"pose\" as in nemo pose --json and "
                     "\"latency_ms\" (its detection and PnP). Progress and frames per second on "
                     "stderr; Ctrl-C stops after the current frame and keeps every finished one.",
                  specs))
        return 0;
    const Reporter r = start(a);
    NEMO_CHECK(a.get("video").has_value() != a.get("camera").has_value(),
               "give exactly one of --video or --camera (see nemo track --help)");
    const std::vector<std::string> nemo_paths = a.get_all("nemo");
    NEMO_CHECK(!nemo_paths.empty(), "missing --nemo (see nemo track --help)");
    NEMO_CHECK(!(a.get("box") && a.flag("detect")), "give --box or --detect, not both");
    NEMO_CHECK(!a.get("detect-every") || a.flag("detect"), "--detect-every needs --detect");
    const int detect_every = a.get_int("detect-every", 1);
    NEMO_CHECK(detect_every >= 1, "--detect-every must be >= 1, got ", detect_every);
    const int max_frames = a.get_int("max-frames", -1);
    NEMO_CHECK(!a.get("max-frames") || max_frames >= 1, "--max-frames must be >= 1");
    const double image_fps = a.get_double("fps", 30.0);
    NEMO_CHECK(image_fps > 0, "--fps must be > 0");
    const geometry::DetectParams dp = detect_params(a);
    const bool official = official_resize(a);
    std::optional<geometry::Box> fixed_box;
    if (a.get("box")) fixed_box = parse_box(a, "box");
    const geometry::Intrinsics K = parse_intrinsics(a);
    const std::string out_path = a.require("out");
    if (out_path != "-") check_writable_parent(out_path);

    std::unique_ptr<FrameSource> source =
        a.get("video") ? open_video(*a.get("video"), image_fps) : open_camera(a.get_int("camera", 0));
    std::optional<VideoSink> video;
    if (auto v = a.get("out-video")) video.emplace(*v, source->fps());
    std::vector<NemoObject> nemos;
    std::vector<Tracked> objects;
    for (const auto& p : nemo_paths) {
        nemos.push_back(load_nemo(p));
        Tracked t{p, std::filesystem::path(p).stem().string(), {}, {}, 0, {}};
        objects.push_back(t);
    }
    const Model model = load_model(a, r);
    const auto& cm = model.config().dpt_conf_mode;
    const geometry::PoseParams params = pose_params(a, cm.name, cm.vmin, cm.vmax);
    for (size_t k = 0; k < objects.size(); ++k) {
        nemo_bounds(nemos[k], params.nemo_scale, objects[k].lo, objects[k].hi);
        const auto& o = objects[k];
        objects[k].axis = 0.5 * std::max({o.hi[0] - o.lo[0], o.hi[1] - o.lo[1], o.hi[2] - o.lo[2]});
    }
    const Stream stream(model, std::move(nemos), a.flag("force"));
    r.progress("tracking " + std::to_string(objects.size()) + " NeMO(s) on " + source->name());

    JsonlSink jsonl(out_path);
    const SignalGuard signals;
    bool reader_gone = false;
    Frame frame;
    int frames = 0, with_pose = 0;
    double latency_total = 0;
    Stopwatch since_report;
    int frames_at_report = 0;
    while (!g_interrupted && !reader_gone && (max_frames < 0 || frames < max_frames) && source->next(frame)) {
        Stopwatch frame_clock;
        const int64_t H = frame.rgb.size(0), W = frame.rgb.size(1);
        std::vector<double> object_ms(objects.size(), 0.0);
        // Boxes: fixed, the centre square, or detection (on every K-th frame; in between the
        // last boxes are kept).
        if (!a.flag("detect")) {
            for (auto& o : objects)
                o.box = fixed_box ? *fixed_box : official ? centre_square(H, W) : center_crop_box(H, W, std::min(H, W));
        } else if (frames % detect_every == 0) {
            for (size_t k = 0; k < objects.size(); ++k) {
                Stopwatch w;
                const geometry::DecodeFn decode = [&](const std::vector<Tensor>& crops) {
                    const DecodedMaps m = stream.decode_with(int64_t(k), crops);
                    std::vector<geometry::DecodedMaps> out;
                    for (int64_t i = 0; i < int64_t(crops.size()); ++i) out.push_back(crop_maps(m, i));
                    return out;
                };
                const auto det = geometry::detect(frame.rgb, decode, dp);
                objects[k].box.reset();
                if (!det.instances.empty())
                    objects[k].box = geometry::square_box_around(det.instances[0].box, int(W), int(H));
                object_ms[k] += ms_since(w);
            }
        }
        // Decode: one crop for all when the boxes are shared, else each object's own.
        // The official loaders cut and resize the 8-bit frame (exactly the decoded values).
        const RgbImage frame8 = official ? to_rgb8(frame.rgb) : RgbImage{};
        std::vector<Tensor> crops;
        std::vector<int64_t> which;
        for (size_t k = 0; k < objects.size(); ++k)
            if (objects[k].box) {
                which.push_back(int64_t(k));
                if (!a.flag("detect") && !crops.empty()) continue;
                crops.push_back(official ? box_crop(frame8, *objects[k].box, true, model.image_size())
                                         : crop_of(frame.rgb, *objects[k].box));
            }
        Stopwatch decode_clock;
        DecodedMaps maps;
        if (!which.empty())
            maps = crops.size() == 1 && which.size() == objects.size() ? stream.decode(crops)
                                                                       : stream.decode(crops, which);
        const double decode_ms = ms_since(decode_clock);

        RgbImage picture;
        if (video) picture = official ? frame8 : to_rgb8(frame.rgb);
        nlohmann::json jo = nlohmann::json::array();
        for (size_t k = 0, row = 0; k < objects.size(); ++k) {
            const Tracked& o = objects[k];
            nlohmann::json e = {{"nemo", o.path}, {"label", o.label}};
            geometry::PoseResult pose;
            if (!o.box) {
                pose.reason = "not detected";
                e["box"] = nullptr;
                e["mask_area"] = e["amodal_area"] = 0;
            } else {
                Stopwatch w;
                const geometry::DecodedMaps m = crop_maps(maps, int64_t(row++));
                pose = geometry::estimate_pose(m.pts3d, m.conf, *o.box, K, params);
                object_ms[k] += ms_since(w);
                const auto& b = *o.box;
                e["box"] = {b.x0, b.y0, b.x1, b.y1};
                e["mask_area"] = mask_area(m.mask, b);
                e["amodal_area"] = mask_area(m.mask_full, b);
                if (video) {
                    const auto& colour = kColours[k % kColours.size()];
                    tint_mask(picture, m.mask, b, colour);
                    if (pose.ok) draw_pose(picture, pose.T, K, o.axis, o.lo, o.hi);
                    draw_box(picture, b, o.label + (pose.ok ? "" : " (no pose)"), colour);
                }
            }
            with_pose += pose.ok;
            e["pose"] = pose_json(pose);
            e["latency_ms"] = object_ms[k];
            jo.push_back(e);
        }
        const double latency_ms = ms_since(frame_clock);
        const nlohmann::json line = {{"frame", frames},     {"t", frame.time_s},
                                     {"objects", jo},       {"latency_ms", latency_ms},
                                     {"decode_ms", decode_ms}};
        const std::string text = line.dump() + "\n";
        reader_gone = !jsonl.write_line(text);
        if (video) video->write(picture);
        latency_total += latency_ms;
        ++frames;
        if (since_report.seconds() >= 1.0) {
            char buf[160];
            std::snprintf(buf, sizeof buf, "  frame %d: %.1f frames/s, %.0f ms this frame", frames,
                          (frames - frames_at_report) / since_report.seconds(), latency_ms);
            r.progress(buf);
            since_report.restart();
            frames_at_report = frames;
        }
    }
    NEMO_CHECK(frames > 0, source->name(), ": no frame was processed");
    jsonl.finish();
    if (video) video->commit();
    char buf[200];
    std::snprintf(buf, sizeof buf, "%d frame(s)%s, %.1f ms per frame, %d pose(s) found -> %s",
                  frames, g_interrupted ? " (stopped by Ctrl-C)" : reader_gone ? " (the reader of stdout went away)" : "",
                  latency_total / frames, with_pose, jsonl.name().c_str());
    r.summary("track", buf);
    return 0;
}

}  // namespace nemo::cli
