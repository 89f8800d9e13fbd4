// nemo track: decode -> mask -> pose for one or more NeMOs on every frame of a video, a
// camera or an image sequence. A client of the public API (nemo/nemo.hpp): the frames are
// read on their own thread (cli/video.hpp), decoded by an api::Stream, posed by PnP on
// its outputs; each frame's JSON line is written as soon as it is done (cli/jsonl_sink.hpp).
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <nemo/nemo.hpp>
#include <nlohmann/json.hpp>
#include <optional>

#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/jsonl_sink.hpp"
#include "cli/pictures.hpp"
#include "cli/pose_options.hpp"
#include "cli/video.hpp"
#include "core/error.hpp"
#include "core/image.hpp"

namespace nemo::cli {
namespace {

using Clock = std::chrono::steady_clock;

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
    std::optional<api::Box> box;  // this frame's square crop box, if any
};

double ms_between(Clock::time_point from, Clock::time_point to) {
    return std::chrono::duration<double, std::milli>(to - from).count();
}

// Pixels of an S x S crop mask above 0.5, in frame pixels of the crop box.
double mask_area(const Tensor& mask, const api::Box& box) {
    int64_t n = 0;
    for (int64_t i = 0; i < mask.numel(); ++i) n += mask.data()[i] > 0.5f;
    const double px = (box.x1 - box.x0) / double(mask.size(0));
    return double(n) * px * px;
}

// Latencies in 1 ms bins up to 10 s (the last bin holds the rest): percentiles of a run
// of any length in fixed memory.
class LatencyHistogram {
public:
    void add(double ms) { ++bins_[size_t(std::clamp(ms, 0.0, double(bins_.size() - 1)))]; }
    double percentile(double p, int64_t count) const {
        int64_t seen = 0;
        for (size_t i = 0; i < bins_.size(); ++i)
            if ((seen += bins_[i]) >= std::ceil(p * double(count))) return double(i + 1);
        return double(bins_.size());
    }

private:
    std::array<int64_t, 10000> bins_{};
};

}  // namespace

int cmd_track(int argc, char** argv) {
    const auto specs = with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"video", "FILE|DIR|GLOB", "frames from a video file, or the images of a directory or glob (name order)"},
            {"camera", "N", "frames from camera N (/dev/videoN); the newest frame only"},
            {"realtime", "", "with --video: frames released at their time stamps, the newest frame only (as a camera)"},
            {"nemo", "OBJ", "a NeMO to track; repeat for several objects", true},
            {"box", "X0,Y0,X1,Y1", "fixed square crop box for every NeMO (default: the frame's centre square)"},
            {"detect", "", "find each NeMO by detection, then crop around its last box"},
            {"detect-every", "K", "with --detect: detect on every K-th processed frame (default 1)"},
            {"intrinsics", "FX,FY,CX,CY", "camera intrinsics of the frames, pixels"},
            {"out", "FILE.jsonl|-", "one JSON object per line and frame, appended and flushed line by line; - for stdout"},
            {"out-video", "FILE", "the annotated frames as a video (.mp4, .mov, .avi, .mkv)"},
            {"fps", "F", "frame rate of an image sequence (time stamps, --realtime, --out-video; default 30)"},
            {"max-frames", "N", "stop after N processed frames"},
            {"force", "", "use NeMOs encoded with other weights"},
            resize_option(),
        },
        concat(detect_options(), pose_options())));
    Args a("track", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo track [--weights W] (--video FILE|DIR|GLOB [--realtime] | --camera N) "
                     "--nemo A.nemo [--nemo B.nemo ...] [--box X0,Y0,X1,Y1 | --detect [--detect-every K]] "
                     "--intrinsics FX,FY,CX,CY --out FILE.jsonl|- [--out-video FILE]\n\n"
                     "Frames through decode -> mask -> pose for each NeMO. A video file or images are "
                     "read frame by frame in order; a camera, or a video with --realtime (released by "
                     "the clock at its time stamps), gives the newest frame only: frames that arrive "
                     "while the engine is busy are dropped and counted. FILE.jsonl gets one line per "
                     "processed frame, appended and written whole as soon as the frame is done (a "
                     "reader tailing it sees whole lines only; a killed run keeps every finished "
                     "frame); --out - writes the lines to stdout and nothing else there. A line: "
                     "\"frame\" (its number in the source), \"dropped_before\" (source frames "
                     "skipped since the previous line), \"t\" (seconds), \"latency_ms\" (from the "
                     "frame's capture to its line), \"decode_ms\", \"stages_ms\" (wait from capture "
                     "to start, detect, preprocess, backbone, tokens, head, pnp, annotate) and "
                     "\"objects\", per NeMO its \"box\" (null when not detected), \"mask_area\" and "
                     "\"amodal_area\" (frame pixels), \"pose\" as in nemo pose --json and "
                     "\"latency_ms\" (its detection and PnP). Progress and frames per second on "
                     "stderr; Ctrl-C stops after the current frame and keeps every finished one.",
                  specs))
        return 0;
    const Reporter r = start(a);
    NEMO_CHECK(a.get("video").has_value() != a.get("camera").has_value(),
               "give exactly one of --video or --camera (see nemo track --help)");
    const bool realtime = a.flag("realtime");
    NEMO_CHECK(!realtime || a.get("video"), "--realtime needs --video (a camera always is)");
    const std::vector<std::string> nemo_paths = a.get_all("nemo");
    NEMO_CHECK(!nemo_paths.empty(), "missing --nemo (see nemo track --help)");
    NEMO_CHECK(!(a.get("box") && a.flag("detect")), "give --box or --detect, not both");
    NEMO_CHECK(!a.get("detect-every") || a.flag("detect"), "--detect-every needs --detect");
    const bool detect = a.flag("detect");
    const int detect_every = a.get_int("detect-every", 1);
    NEMO_CHECK(detect_every >= 1, "--detect-every must be >= 1, got ", detect_every);
    const int max_frames = a.get_int("max-frames", -1);
    NEMO_CHECK(!a.get("max-frames") || max_frames >= 1, "--max-frames must be >= 1");
    const double image_fps = a.get_double("fps", 30.0);
    NEMO_CHECK(image_fps > 0, "--fps must be > 0");
    const api::DetectParams dp = api_detect_params(a);
    const bool official = official_resize(a);
    std::optional<api::Box> fixed_box;
    if (a.get("box")) fixed_box = api_box(parse_box(a, "box"));
    const api::Intrinsics K = api_intrinsics(parse_intrinsics(a));
    const std::string out_path = a.require("out");
    if (out_path != "-") check_writable_parent(out_path);

    std::unique_ptr<FrameSource> source =
        a.get("video") ? open_video(*a.get("video"), image_fps) : open_camera(a.get_int("camera", 0));
    const bool newest = realtime || source->is_camera();
    std::optional<VideoSink> video;
    if (auto v = a.get("out-video")) video.emplace(*v, source->fps());
    std::vector<api::Nemo> nemos;
    for (const auto& p : nemo_paths) nemos.push_back(api::Nemo::load(p));
    const api::Model& model = open_model(a, r);
    const api::ModelInfo info = model.info();
    const api::PoseParams params = pose_params(a, model.pose_params());
    std::vector<Tracked> objects;
    std::vector<const api::Nemo*> handles;
    for (size_t k = 0; k < nemos.size(); ++k) {
        Tracked t{nemo_paths[k], std::filesystem::path(nemo_paths[k]).stem().string(), {}, {}, 0, {}};
        nemo_bounds(nemos[k], params.nemo_scale, t.lo, t.hi);
        t.axis = 0.5 * std::max({t.hi[0] - t.lo[0], t.hi[1] - t.lo[1], t.hi[2] - t.lo[2]});
        objects.push_back(t);
        handles.push_back(&nemos[k]);
    }
    const api::Stream stream(model, handles, a.flag("force"));
    r.progress("tracking " + std::to_string(objects.size()) + " NeMO(s) on " + source->name() +
               (newest ? " (newest frame only)" : ""));
    // From here the source is read on its own thread; --realtime's clock starts now.
    source = read_ahead(std::move(source), newest ? Delivery::newest_frame : Delivery::every_frame, realtime);

    JsonlSink jsonl(out_path);
    const SignalGuard signals;
    bool reader_gone = false;
    Frame frame;
    int64_t frames = 0, with_pose = 0, dropped = 0;
    double latency_total = 0;
    LatencyHistogram latencies;
    Stopwatch since_report, since_first;
    int64_t frames_at_report = 0;
    while (!g_interrupted && !reader_gone && (max_frames < 0 || frames < max_frames) && source->next(frame)) {
        const Clock::time_point started = Clock::now();
        if (frames == 0) since_first.restart();
        const int64_t H = frame.rgb.height, W = frame.rgb.width;
        std::vector<double> object_ms(objects.size(), 0.0);
        // Boxes: fixed, the centre square, or detection (on every K-th frame; in between the
        // last boxes are kept).
        Stopwatch stage;
        if (!detect) {
            for (auto& o : objects)
                o.box = fixed_box ? *fixed_box
                                  : api_box(official ? centre_square(H, W) : center_crop_box(H, W, std::min(H, W)));
        } else if (frames % detect_every == 0) {
            const Tensor image = image_to_tensor(frame.rgb);
            for (size_t k = 0; k < objects.size(); ++k) {
                Stopwatch w;
                const api::Detection det = model.detect(nemos[k], {image.data(), H, W}, dp, a.flag("force"));
                objects[k].box.reset();
                if (det.size() > 0) objects[k].box = det.instance(0).pose_box;
                object_ms[k] += w.seconds() * 1e3;
            }
        }
        const double detect_ms = stage.seconds() * 1e3;
        // Decode: one crop for all when the boxes are shared, else each object's own. The
        // official loaders cut and resize the 8-bit frame (exactly the decoded values).
        stage.restart();
        std::vector<Tensor> crops;
        std::vector<int64_t> which;
        for (size_t k = 0; k < objects.size(); ++k)
            if (objects[k].box) {
                which.push_back(int64_t(k));
                if (!detect && !crops.empty()) continue;
                crops.push_back(box_crop(frame.rgb, cli_box(*objects[k].box), official, info.image_size));
            }
        const double cut_ms = stage.seconds() * 1e3;
        stage.restart();
        api::StreamTimings engine;
        api::Outputs maps;
        if (!which.empty()) {
            const bool shared = crops.size() == 1 && which.size() == objects.size();
            maps = decode_timed(stream, api_images(crops), shared ? std::span<const int64_t>() : which, engine);
        }
        const double decode_ms = stage.seconds() * 1e3;

        stage.restart();
        std::vector<api::Pose> poses(objects.size());
        for (size_t k = 0, row = 0; k < objects.size(); ++k)
            if (objects[k].box) {
                Stopwatch w;
                poses[k] = maps.pose(int64_t(row++), *objects[k].box, K, params);
                object_ms[k] += w.seconds() * 1e3;
            } else {
                std::snprintf(poses[k].reason, sizeof poses[k].reason, "not detected");
            }
        const double pnp_ms = stage.seconds() * 1e3;

        stage.restart();
        RgbImage picture;
        if (video) picture = frame.rgb;
        const Tensor masks = maps ? tensor_of(maps.map(NEMO_MAP_MASK)) : Tensor();
        const Tensor amodal = maps ? tensor_of(maps.map(NEMO_MAP_MASK_FULL)) : Tensor();
        nlohmann::json jo = nlohmann::json::array();
        for (size_t k = 0, row = 0; k < objects.size(); ++k) {
            const Tracked& o = objects[k];
            nlohmann::json e = {{"nemo", o.path}, {"label", o.label}};
            if (!o.box) {
                e["box"] = nullptr;
                e["mask_area"] = e["amodal_area"] = 0;
            } else {
                const api::Box& b = *o.box;
                const Tensor mask = masks[int64_t(row)], full = amodal[int64_t(row)];
                ++row;
                e["box"] = {b.x0, b.y0, b.x1, b.y1};
                e["mask_area"] = mask_area(mask, b);
                e["amodal_area"] = mask_area(full, b);
                if (video) {
                    const auto& colour = kColours[k % kColours.size()];
                    tint_mask(picture, mask, cli_box(b), colour);
                    if (poses[k].ok) {
                        std::array<double, 16> T;
                        std::copy(poses[k].T, poses[k].T + 16, T.begin());
                        draw_pose(picture, T, {K.fx, K.fy, K.cx, K.cy}, o.axis, o.lo, o.hi);
                    }
                    draw_box(picture, cli_box(b), o.label + (poses[k].ok ? "" : " (no pose)"), colour);
                }
            }
            with_pose += poses[k].ok;
            e["pose"] = pose_json(poses[k]);
            e["latency_ms"] = object_ms[k];
            jo.push_back(e);
        }
        if (video) video->write(picture);
        const double annotate_ms = stage.seconds() * 1e3;

        const nlohmann::json stages = {
            {"wait", ms_between(frame.captured, started)},
            {"detect", detect_ms},
            {"preprocess", cut_ms + engine.preprocess_ms},
            {"backbone", engine.backbone_ms},
            {"tokens", engine.tokens_ms},
            {"head", engine.head_ms},
            {"pnp", pnp_ms},
            {"annotate", annotate_ms},
        };
        nlohmann::json line = {{"frame", frame.index}, {"dropped_before", frame.dropped},
                               {"t", frame.time_s},    {"objects", jo},
                               {"decode_ms", decode_ms}, {"stages_ms", stages}};
        // Capture to this line: measured as the line goes out (its one write() follows).
        const double latency_ms = ms_between(frame.captured, Clock::now());
        line["latency_ms"] = latency_ms;
        reader_gone = !jsonl.write_line(line.dump() + "\n");
        latency_total += latency_ms;
        latencies.add(latency_ms);
        dropped += frame.dropped;
        ++frames;
        if (since_report.seconds() >= 1.0) {
            char buf[160];
            std::snprintf(buf, sizeof buf, "  frame %lld: %.1f frames/s, %.0f ms latency, %lld dropped",
                          (long long)frame.index, double(frames - frames_at_report) / since_report.seconds(),
                          latency_ms, (long long)dropped);
            r.progress(buf);
            since_report.restart();
            frames_at_report = frames;
        }
    }
    NEMO_CHECK(frames > 0, source->name(), ": no frame was processed");
    jsonl.finish();
    if (video) video->commit();
    char buf[320];
    std::snprintf(buf, sizeof buf,
                  "%lld frame(s)%s, %.2f frames/s, latency mean %.0f ms, p95 %.0f ms, %lld dropped, "
                  "%lld pose(s) found -> %s",
                  (long long)frames,
                  g_interrupted ? " (stopped by Ctrl-C)" : reader_gone ? " (the reader of stdout went away)" : "",
                  double(frames) / since_first.seconds(), latency_total / double(frames),
                  latencies.percentile(0.95, frames), (long long)dropped, (long long)with_pose,
                  jsonl.name().c_str());
    r.summary("track", buf);
    return 0;
}

}  // namespace nemo::cli
