// nemo track: decode -> mask -> pose (-> ICP with depth) for one or more NeMOs on every
// frame of a video, a camera or an image sequence. A client of the public API
// (nemo/nemo.hpp): the frames are read on their own thread (cli/video.hpp), cut along each
// NeMO's box (its last pose's, detection's or the fixed one), decoded by an api::Stream and
// posed by api::frame_poses; each frame's JSON line is written as soon as it is done
// (cli/jsonl_sink.hpp).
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

// Where an object's crop came from on a frame.
enum class CropSource { pose, detect, box };
const char* crop_name(CropSource c) { return c == CropSource::pose ? "pose" : c == CropSource::detect ? "detect" : "box"; }

// What one NeMO brings to every frame, and what it keeps from the last one.
struct Tracked {
    std::string path, label;
    std::array<double, 3> lo{}, hi{};
    double axis = 0;
    std::optional<api::Box> box;       // this frame's square crop box, if any
    CropSource source = CropSource::box;
    std::optional<api::Box> detected;  // the last detection's box (--detect)
    std::optional<api::Pose> last;     // the last frame's accepted pose (refined where ICP took)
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

// What the command line asks of a run, checked before the model loads.
struct TrackSetup {
    std::unique_ptr<FrameSource> source;
    bool newest = false, realtime = false, detect = false, official = true, force = false;
    bool follow = true, depth_optional = false;
    int detect_every = 1, max_frames = -1;
    std::optional<api::Box> fixed_box;
    api::Intrinsics K{};
    api::DetectParams dp;
    api::PoseBoxParams box_params;
    std::optional<DepthFrames> depth;
    double depth_scale = 0;
    api::IcpParams icp;
    std::string out_path;
    std::optional<VideoSink> video;
};

std::vector<OptionSpec> track_options() {
    const api::IcpParams icp;
    return with_common(concat(
        {
            {"weights", "W", "model weights (default: the bundled model)"},
            {"video", "FILE|DIR|GLOB", "frames from a video file, or the images of a directory or glob (name order)"},
            {"camera", "N", "frames from camera N (/dev/videoN); the newest frame only"},
            {"realtime", "", "with --video: frames released at their time stamps, the newest frame only (as a camera)"},
            {"nemo", "OBJ", "a NeMO to track; repeat for several objects", true},
            {"box", "X0,Y0,X1,Y1", "fixed square crop box for every NeMO (default: the frame's centre square)"},
            {"detect", "", "find each NeMO by detection, then crop around its last box"},
            {"detect-every", "K", "with --detect: detect on every K-th processed frame (default 1)"},
            {"no-pose-crop", "", "cut every frame along the fixed box, centre square or detection, never the last pose"},
            {"intrinsics", "FX,FY,CX,CY", "camera intrinsics of the frames, pixels"},
            {"out", "FILE.jsonl|-", "one JSON object per line and frame, appended and flushed line by line; - for stdout"},
            {"out-video", "FILE", "the annotated frames as a video (.mp4, .mov, .avi, .mkv)"},
            {"fps", "F", "frame rate of an image sequence (time stamps, --realtime, --out-video; default 30)"},
            {"max-frames", "N", "stop after N processed frames"},
            {"force", "", "use NeMOs encoded with other weights"},
            resize_option(),
        },
        concat(depth_options("DIR|GLOB",
                             "16-bit depth PNGs paired with the --video images by name (depth/000123.png with "
                             "rgb/000123.png), registered to the colour frames in the --intrinsics camera: every pose "
                             "is refined by ICP as nemo pose --depth does (at most " +
                                 std::to_string(icp.max_iterations) +
                                 " iterations over the NeMO's points against the depth pixels in the crop's mask)"),
               concat({{"depth-optional", "", "a frame whose depth frame is missing or of another size is tracked "
                                              "without ICP (its reason in the line) instead of failing"}},
                      concat(crop_options(), concat(detect_options(), pose_options()))))));
}

constexpr const char* kTrackUsage =
    "usage: nemo track [--weights W] (--video FILE|DIR|GLOB [--realtime] | --camera N) "
    "--nemo A.nemo [--nemo B.nemo ...] [--box X0,Y0,X1,Y1 | --detect [--detect-every K]] "
    "--intrinsics FX,FY,CX,CY [--depth DIR|GLOB --depth-scale S [--depth-optional]] "
    "--out FILE.jsonl|- [--out-video FILE]\n\n"
    "Frames through decode -> mask -> pose (-> ICP with --depth) for each NeMO. A NeMO whose "
    "pose was found on the last frame is cut along the square box around its points projected "
    "at that pose (\"crop\": \"pose\"); else along its detection (--detect, \"detect\") or the "
    "fixed box or centre square (\"box\"). A video file or images are "
    "read frame by frame in order; a camera, or a video with --realtime (released by "
    "the clock at its time stamps), gives the newest frame only: frames that arrive "
    "while the engine is busy are dropped and counted. FILE.jsonl gets one line per "
    "processed frame, appended and written whole as soon as the frame is done (a "
    "reader tailing it sees whole lines only; a killed run keeps every finished "
    "frame); --out - writes the lines to stdout and nothing else there. A line: "
    "\"frame\" (its number in the source), \"dropped_before\" (source frames "
    "skipped since the previous line), \"t\" (seconds), \"latency_ms\" (from the "
    "frame's capture to its line), \"decode_ms\", \"stages_ms\" (wait from capture "
    "to start, detect, preprocess, backbone, tokens, head, pnp, icp (reading the depth frame "
    "and ICP), annotate) and \"objects\", per NeMO its \"box\" (null when not detected), "
    "\"crop\" (pose, detect or box), \"mask_area\" and "
    "\"amodal_area\" (frame pixels), \"pose\" (PnP) as in nemo pose --json, with --depth "
    "\"icp\" (\"ok\", \"T\" the refined pose, \"fitness\" = inliers / correspondences, "
    "\"inlier_rmse\" in metres, \"scale\", \"iterations\", ... and \"reason\" when not refined) and "
    "\"latency_ms\" (its detection, PnP and ICP). Progress and frames per second on "
    "stderr; Ctrl-C stops after the current frame and keeps every finished one.";

// Fills `s` (a VideoSink does not move).
void track_setup(const Args& a, TrackSetup& s) {
    NEMO_CHECK(a.get("video").has_value() != a.get("camera").has_value(),
               "give exactly one of --video or --camera (see nemo track --help)");
    s.realtime = a.flag("realtime");
    NEMO_CHECK(!s.realtime || a.get("video"), "--realtime needs --video (a camera always is)");
    NEMO_CHECK(!a.get_all("nemo").empty(), "missing --nemo (see nemo track --help)");
    NEMO_CHECK(!(a.get("box") && a.flag("detect")), "give --box or --detect, not both");
    NEMO_CHECK(!a.get("detect-every") || a.flag("detect"), "--detect-every needs --detect");
    s.detect = a.flag("detect");
    s.detect_every = a.get_int("detect-every", 1);
    NEMO_CHECK(s.detect_every >= 1, "--detect-every must be >= 1, got ", s.detect_every);
    s.max_frames = a.get_int("max-frames", -1);
    NEMO_CHECK(!a.get("max-frames") || s.max_frames >= 1, "--max-frames must be >= 1");
    const double image_fps = a.get_double("fps", 30.0);
    NEMO_CHECK(image_fps > 0, "--fps must be > 0");
    s.dp = detect_params(a);
    s.official = official_resize(a);
    s.force = a.flag("force");
    s.follow = !a.flag("no-pose-crop");
    s.box_params = crop_params(a);
    NEMO_CHECK(s.follow || !a.get("crop-margin"), "--crop-margin is for pose crops: not with --no-pose-crop");
    if (a.get("box")) s.fixed_box = parse_box(a, "box");
    s.K = parse_intrinsics(a);
    if (const auto icp = icp_params(a, true)) {
        s.icp = *icp;
        s.depth_scale = depth_scale(a);
        NEMO_CHECK(s.depth_scale > 0, "--depth-scale must be > 0");
        s.depth.emplace(*a.get("depth"));
        s.depth_optional = a.flag("depth-optional");
    }
    NEMO_CHECK(!a.flag("depth-optional") || s.depth, "--depth-optional needs --depth");
    s.out_path = a.require("out");
    if (s.out_path != "-") check_writable_parent(s.out_path);
    s.source = a.get("video") ? open_video(*a.get("video"), image_fps) : open_camera(a.get_int("camera", 0));
    s.newest = s.realtime || s.source->is_camera();
    if (s.depth) {  // every colour frame's depth frame is there, before any work
        const std::vector<std::string> colour = s.source->files();
        NEMO_CHECK(!colour.empty(), "--depth pairs depth PNGs with images: ", s.source->name(),
                   " is not a directory or glob of images");
        for (const std::string& c : colour)
            NEMO_CHECK(s.depth_optional || !s.depth->find(c).empty(), "no depth frame ", s.depth->expected(c),
                       " for ", c, " (--depth-optional tracks such frames without ICP)");
    }
    if (auto v = a.get("out-video")) s.video.emplace(*v, s.source->fps());
}

// One frame's work, step by step, with each step's milliseconds.
struct FrameWork {
    std::vector<double> object_ms;  // per NeMO: its detection, PnP and ICP
    std::vector<Tensor> crops;      // decoded against the NeMOs of `which` (or one for all)
    std::vector<int64_t> which;
    bool shared = false;            // one crop against every NeMO
    api::DecodeTimings engine;
    api::Outputs maps;
    std::optional<api::DepthImage> depth;
    std::string no_depth;           // why the frame has no depth (--depth-optional)
    std::vector<api::Pose> poses;
    std::vector<std::optional<api::IcpResult>> icp;
    double detect_ms = 0, cut_ms = 0, decode_ms = 0, pnp_ms = 0, icp_ms = 0, annotate_ms = 0;
};

// The frame's depth, read and checked against the colour frame; with --depth-optional a
// missing or mis-sized one leaves the frame without ICP and says why.
void read_depth(const TrackSetup& s, const Frame& frame, FrameWork& w) {
    const Stopwatch stage;
    const std::string path = s.depth->find(frame.path);
    std::string problem;
    if (path.empty()) {
        problem = "no depth frame " + s.depth->expected(frame.path) + " for " + frame.path;
    } else {
        try {
            w.depth = api::load_depth(path, s.depth_scale);
        } catch (const api::Error& e) {
            fail(e.what(), " (the depth frame of ", frame.path, ")");
        }
        if (w.depth->height != frame.rgb.height || w.depth->width != frame.rgb.width) {
            problem = "depth frame " + path + " is " + std::to_string(w.depth->width) + " x " +
                      std::to_string(w.depth->height) + " pixels, colour frame " + frame.path + " " +
                      std::to_string(frame.rgb.width) + " x " + std::to_string(frame.rgb.height) +
                      ": the depth must be registered to the colour frames";
            w.depth.reset();
        }
    }
    NEMO_CHECK(problem.empty() || s.depth_optional, problem, " (--depth-optional tracks such frames without ICP)");
    w.no_depth = problem;
    w.icp_ms += stage.seconds() * 1e3;
}

// Boxes: the last pose's, else fixed, the centre square, or detection (on every K-th frame,
// and at once for a NeMO that lost its pose; in between its last detection is kept).
void choose_boxes(const TrackSetup& s, const api::Model& model, const std::vector<api::Nemo>& nemos,
                  const RgbImage& rgb, int64_t frame_number, std::vector<Tracked>& objects, FrameWork& w) {
    const Stopwatch stage;
    const int64_t H = rgb.height, W = rgb.width;
    std::optional<Tensor> image;  // converted once, for detection
    for (size_t k = 0; k < objects.size(); ++k) {
        Tracked& o = objects[k];
        if (s.follow && o.last) {
            const api::PredictedBox b = api::pose_box(nemos[k], *o.last, s.K, H, W, s.box_params);
            if (b.found) {
                o.box = b.box;
                o.source = CropSource::pose;
                o.detected.reset();  // the object moved since
                continue;
            }
        }
        if (!s.detect) {
            o.box = s.fixed_box ? *s.fixed_box : centre_square(H, W, s.official);
            o.source = CropSource::box;
            continue;
        }
        if (frame_number % s.detect_every == 0 || o.source == CropSource::pose) {  // or it lost its pose
            const Stopwatch t;
            if (!image) image = image_to_tensor(rgb);
            const api::Detection det = model.detect(nemos[k], {image->data(), H, W}, s.dp, s.force);
            o.detected.reset();
            if (det.size() > 0) o.detected = det.instance(0).pose_box;
            w.object_ms[k] += t.seconds() * 1e3;
        }
        o.box = o.detected;
        o.source = CropSource::detect;
    }
    w.detect_ms = stage.seconds() * 1e3;
}

// Decode: one crop for all when every NeMO has the fixed box or centre square, else each
// its own. The official loaders cut and resize the 8-bit frame (exactly the decoded values).
void decode_crops(const TrackSetup& s, const api::Stream& stream, int64_t side, const RgbImage& rgb,
                  const std::vector<Tracked>& objects, FrameWork& w) {
    Stopwatch stage;
    w.shared = std::all_of(objects.begin(), objects.end(),
                           [](const Tracked& o) { return o.box && o.source == CropSource::box; });
    for (size_t k = 0; k < objects.size(); ++k)
        if (objects[k].box) {
            w.which.push_back(int64_t(k));
            if (w.shared && !w.crops.empty()) continue;
            w.crops.push_back(box_crop(rgb, *objects[k].box, s.official, side));
        }
    w.cut_ms = stage.seconds() * 1e3;
    stage.restart();
    if (!w.which.empty())
        w.maps = stream.decode(api_images(w.crops),
                               api::DecodeOptions().pair(w.shared ? std::span<const int64_t>() : w.which).time(w.engine));
    w.decode_ms = stage.seconds() * 1e3;
}

// PnP on each decoded row, refined by ICP where the frame has depth; the accepted poses
// are the next frame's crops.
void find_poses(const TrackSetup& s, const api::PoseParams& params, std::span<const api::Nemo* const> nemos,
                std::vector<Tracked>& objects, FrameWork& w) {
    w.poses.resize(objects.size());
    w.icp.resize(objects.size());
    for (size_t k = 0; k < objects.size(); ++k)
        if (!objects[k].box) std::snprintf(w.poses[k].reason, sizeof w.poses[k].reason, "not detected");
    if (!w.which.empty()) {
        std::vector<api::Box> boxes;
        for (int64_t k : w.which) boxes.push_back(*objects[size_t(k)].box);
        const nemo_depth d = w.depth ? w.depth->depth() : nemo_depth{};
        api::PosesTimings t;
        const api::FramePoses fp =
            api::frame_poses(w.maps, boxes, nemos, w.shared ? std::span<const int64_t>() : w.which, s.K,
                             w.depth ? &d : nullptr, params, s.icp, &t);
        for (size_t row = 0; row < w.which.size(); ++row) {
            const size_t k = size_t(w.which[row]);
            w.poses[k] = fp.pnp[row];
            if (w.depth) w.icp[k] = fp.icp[row];
            w.object_ms[k] += fp.row_ms[row];
        }
        w.pnp_ms = t.pnp_ms;
        w.icp_ms += t.icp_ms;
    }
    for (size_t k = 0; k < objects.size(); ++k) {
        std::optional<api::Pose>& last = objects[k].last;
        last.reset();
        if (!w.poses[k].ok) continue;
        last = w.poses[k];
        if (w.icp[k] && w.icp[k]->ok) std::copy(w.icp[k]->T, w.icp[k]->T + 16, last->T);
    }
}

// With --depth: the object's ICP entry ("T" the refined pose), or why it was not refined.
nlohmann::json icp_entry(const FrameWork& w, size_t k) {
    if (!w.icp[k]) return {{"ok", false}, {"reason", w.no_depth.empty() ? w.poses[k].reason : w.no_depth}};
    const api::IcpResult& r = *w.icp[k];
    nlohmann::json j = icp_json(r);
    j["T"] = matrix_json(r.T);
    j["fitness"] = r.correspondences > 0 ? double(r.inliers) / r.correspondences : 0.0;
    return j;
}

// The objects' JSON entries and, with --out-video, the frame with their masks, boxes and poses.
nlohmann::json annotate(TrackSetup& s, const RgbImage& rgb, const std::vector<Tracked>& objects, FrameWork& w) {
    const Stopwatch stage;
    RgbImage picture;
    if (s.video) picture = rgb;
    const Tensor masks = w.maps ? tensor_of(w.maps.map(NEMO_MAP_MASK)) : Tensor();
    const Tensor amodal = w.maps ? tensor_of(w.maps.map(NEMO_MAP_MASK_FULL)) : Tensor();
    nlohmann::json jo = nlohmann::json::array();
    for (size_t k = 0, row = 0; k < objects.size(); ++k) {
        const Tracked& o = objects[k];
        nlohmann::json e = {{"nemo", o.path}, {"label", o.label}};
        if (!o.box) {
            e["box"] = e["crop"] = nullptr;
            e["mask_area"] = e["amodal_area"] = 0;
        } else {
            const api::Box& b = *o.box;
            const Tensor mask = masks[int64_t(row)], full = amodal[int64_t(row)];
            ++row;
            e["box"] = box_json(b);
            e["crop"] = crop_name(o.source);
            e["mask_area"] = mask_area(mask, b);
            e["amodal_area"] = mask_area(full, b);
            if (s.video) {
                const auto& colour = kColours[k % kColours.size()];
                tint_mask(picture, mask, b, colour);
                if (o.last) draw_pose(picture, o.last->T, s.K, o.axis, o.lo, o.hi);
                draw_box(picture, b, o.label + (o.last ? "" : " (no pose)"), colour);
            }
        }
        e["pose"] = pose_json(w.poses[k]);
        if (s.depth) e["icp"] = icp_entry(w, k);
        e["latency_ms"] = w.object_ms[k];
        jo.push_back(e);
    }
    if (s.video) s.video->write(picture);
    w.annotate_ms = stage.seconds() * 1e3;
    return jo;
}

// The frame's line, its latency measured as it goes out (its one write() follows).
nlohmann::json frame_line(const Frame& frame, Clock::time_point started, nlohmann::json objects, const FrameWork& w) {
    const nlohmann::json stages = {
        {"wait", ms_between(frame.captured, started)},
        {"detect", w.detect_ms},
        {"preprocess", w.cut_ms + w.engine.preprocess_ms},
        {"backbone", w.engine.backbone_ms},
        {"tokens", w.engine.tokens_ms},
        {"head", w.engine.head_ms},
        {"pnp", w.pnp_ms},
        {"icp", w.icp_ms},
        {"annotate", w.annotate_ms},
    };
    nlohmann::json line = {{"frame", frame.index},     {"dropped_before", frame.dropped},
                           {"t", frame.time_s},        {"objects", std::move(objects)},
                           {"decode_ms", w.decode_ms}, {"stages_ms", stages}};
    line["latency_ms"] = ms_between(frame.captured, Clock::now());
    return line;
}

// Frames, poses, crops, drops and latencies of a run, for the progress lines and the summary.
struct RunStats {
    int64_t frames = 0, with_pose = 0, refined = 0, without_depth = 0, dropped = 0, frames_at_report = 0;
    std::array<int64_t, 3> crops{};  // by CropSource
    double latency_total = 0;
    LatencyHistogram latencies;
    Stopwatch since_report, since_first;

    void add(const Frame& frame, const std::vector<Tracked>& objects, const FrameWork& w, double latency_ms,
             const Reporter& r) {
        for (size_t k = 0; k < objects.size(); ++k) {
            with_pose += w.poses[k].ok;
            refined += w.icp[k] && w.icp[k]->ok;
            if (objects[k].box) ++crops[size_t(objects[k].source)];
        }
        without_depth += !w.no_depth.empty();
        latency_total += latency_ms;
        latencies.add(latency_ms);
        dropped += frame.dropped;
        ++frames;
        if (since_report.seconds() < 1.0) return;
        char buf[160];
        std::snprintf(buf, sizeof buf, "  frame %lld: %.1f frames/s, %.0f ms latency, %lld dropped",
                      (long long)frame.index, double(frames - frames_at_report) / since_report.seconds(),
                      latency_ms, (long long)dropped);
        r.progress(buf);
        since_report.restart();
        frames_at_report = frames;
    }
    std::string summary(bool reader_gone, bool depth, const std::string& out) const {
        char buf[512];
        std::snprintf(buf, sizeof buf,
                      "%lld frame(s)%s, %.2f frames/s, latency mean %.0f ms, p95 %.0f ms, %lld dropped, "
                      "%lld pose(s) found, crops %lld pose / %lld detect / %lld box",
                      (long long)frames,
                      g_interrupted ? " (stopped by Ctrl-C)" : reader_gone ? " (the reader of stdout went away)" : "",
                      double(frames) / since_first.seconds(), latency_total / double(frames),
                      latencies.percentile(0.95, frames), (long long)dropped, (long long)with_pose,
                      (long long)crops[0], (long long)crops[1], (long long)crops[2]);
        std::string text = buf;
        if (depth)
            text += ", " + std::to_string(refined) + " refined by ICP, " + std::to_string(without_depth) +
                    " frame(s) without depth";
        return text + " -> " + out;
    }
};

}  // namespace

int cmd_track(int argc, char** argv) {
    const auto specs = track_options();
    Args a("track", specs, argc, argv, 2);
    if (show_help(a, kTrackUsage, specs)) return 0;
    const Reporter r = start(a);
    TrackSetup s;
    track_setup(a, s);
    const std::vector<std::string> nemo_paths = a.get_all("nemo");
    std::vector<api::Nemo> nemos;
    for (const auto& p : nemo_paths) nemos.push_back(api::Nemo::load(p));
    const api::Model& model = open_model(a, r);
    const int64_t side = model.info().image_size;
    const api::PoseParams params = pose_params(a, model.pose_params());
    s.box_params.nemo_scale = params.nemo_scale;
    std::vector<Tracked> objects;
    std::vector<const api::Nemo*> handles;
    for (size_t k = 0; k < nemos.size(); ++k) {
        Tracked t;
        t.path = nemo_paths[k];
        t.label = std::filesystem::path(nemo_paths[k]).stem().string();
        nemo_bounds(nemos[k], params.nemo_scale, t.lo, t.hi);
        t.axis = 0.5 * std::max({t.hi[0] - t.lo[0], t.hi[1] - t.lo[1], t.hi[2] - t.lo[2]});
        objects.push_back(t);
        handles.push_back(&nemos[k]);
    }
    const api::Stream stream(model, handles, s.force);
    r.progress("tracking " + std::to_string(objects.size()) + " NeMO(s) on " + s.source->name() +
               (s.newest ? " (newest frame only)" : ""));
    // From here the source is read on its own thread; --realtime's clock starts now.
    s.source = read_ahead(std::move(s.source), s.newest ? Delivery::newest_frame : Delivery::every_frame, s.realtime);

    JsonlSink jsonl(s.out_path);
    const SignalGuard signals;
    bool reader_gone = false;
    Frame frame;
    RunStats stats;
    while (!g_interrupted && !reader_gone && (s.max_frames < 0 || stats.frames < s.max_frames) &&
           s.source->next(frame)) {
        const Clock::time_point started = Clock::now();
        if (stats.frames == 0) stats.since_first.restart();
        FrameWork w;
        w.object_ms.assign(objects.size(), 0.0);
        if (s.depth) read_depth(s, frame, w);
        choose_boxes(s, model, nemos, frame.rgb, stats.frames, objects, w);
        decode_crops(s, stream, side, frame.rgb, objects, w);
        find_poses(s, params, handles, objects, w);
        nlohmann::json line = frame_line(frame, started, annotate(s, frame.rgb, objects, w), w);
        const double latency_ms = line["latency_ms"];
        reader_gone = !jsonl.write_line(line.dump() + "\n");
        stats.add(frame, objects, w, latency_ms, r);
    }
    NEMO_CHECK(stats.frames > 0, s.source->name(), ": no frame was processed");
    jsonl.finish();
    if (s.video) s.video->commit();
    r.summary("track", stats.summary(reader_gone, s.depth.has_value(), jsonl.name()));
    return 0;
}

}  // namespace nemo::cli
