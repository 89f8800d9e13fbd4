// `nemo track` end to end with the bundled trained model: a short video the test writes
// itself (OpenCV VideoWriter) from the demo scene (rendered by scripts/make_demo_images.py)
// moved by a few pixels per frame, then a frame without the object; the same frames as a
// glob of PNG images, tracked by two NeMOs with detection; a fast clip with --realtime (the
// newest frame only); and the inputs that must fail
// with one line and no output: a missing video, damaged videos, a camera that does not exist.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <sys/wait.h>
#include <unistd.h>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "core/image.hpp"
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"

namespace fs = std::filesystem;

namespace {

const std::string kDemo = std::string(NEMO_TESTS_DIR) + "/../weights/default/demo";
const std::string kNemo = std::string(NEMO_BUILD_DIR) + "/nemo";
const std::string kIntrinsics = "156.21,156.21,80,80";  // scene.json
const std::string kBox = "66,76,127,137";               // scene.json's box
// Shifts of the scene per frame; the last frame shows no object.
const std::vector<std::pair<int, int>> kShifts = {{0, 0}, {3, -2}, {-4, 2}, {2, 3}};

// The image moved by (dx, dy), edges repeated; `blank` gives a flat grey frame instead.
nemo::RgbImage shifted(const nemo::RgbImage& in, int dx, int dy, bool blank = false) {
    nemo::RgbImage out{in.width, in.height, std::vector<uint8_t>(in.pixels.size(), 128)};
    if (blank) return out;
    for (int y = 0; y < in.height; ++y)
        for (int x = 0; x < in.width; ++x) {
            const int sx = std::clamp(x - dx, 0, in.width - 1), sy = std::clamp(y - dy, 0, in.height - 1);
            std::copy_n(&in.pixels[(size_t(sy) * in.width + sx) * 3], 3, &out.pixels[(size_t(y) * in.width + x) * 3]);
        }
    return out;
}

struct Run {
    int status = -1;
    std::vector<std::string> err;  // stderr lines
};

Run run(const std::string& args, const fs::path& dir) {
    const std::string err = (dir / "stderr.txt").string();
    const int rc = std::system((kNemo + " " + args + " >/dev/null 2>" + err).c_str());
    Run r;
    r.status = WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
    std::ifstream f(err);
    for (std::string line; std::getline(f, line);) r.err.push_back(line);
    return r;
}

// `nemo track ARGS --intrinsics ... --out DIR/track.jsonl`, which must succeed with one
// line per frame; the lines.
std::vector<nlohmann::json> track_lines(const std::string& args, const fs::path& dir, size_t frames) {
    const fs::path out = dir / "track.jsonl";
    const Run r = run("track --quiet " + args + " --intrinsics " + kIntrinsics + " --out " + out.string(), dir);
    INFO((r.err.empty() ? std::string() : r.err[0]));
    REQUIRE(r.status == 0);
    std::ifstream f(out);
    std::vector<nlohmann::json> lines;
    for (std::string line; std::getline(f, line);) lines.push_back(nlohmann::json::parse(line));
    REQUIRE(lines.size() == frames);
    return lines;
}

// Pixels of the truth mask inside the box (frame pixels).
double truth_area(const nemo::RgbImage& truth, double x0, double y0, double x1, double y1) {
    int n = 0;
    for (int y = int(y0); y < int(y1); ++y)
        for (int x = int(x0); x < int(x1); ++x) n += truth.pixels[(size_t(y) * truth.width + x) * 3] > 127;
    return n;
}

}  // namespace

TEST_CASE("track: a video, an image glob, and the inputs that fail", "[e2e][track]") {
    REQUIRE(fs::exists(kNemo));
    const fs::path dir = fs::temp_directory_path() / ("nemo_track_test_" + std::to_string(::getpid()));
    fs::create_directories(dir / "frames");
    struct Cleanup {
        fs::path d;
        ~Cleanup() { fs::remove_all(d); }
    } cleanup{dir};

    // The NeMO as scripts/demo makes it.
    const auto model = nemo::Model::load(std::string(NEMO_TESTS_DIR) + "/../weights/default/model.safetensors");
    std::vector<nemo::Tensor> templates;
    for (int i = 0; i < 4; ++i)
        templates.push_back(nemo::image_to_tensor(
            nemo::load_image(kDemo + "/templates/template_" + std::to_string(i) + ".png")));
    const std::string obj = (dir / "obj.nemo").string();
    model.encode(templates, 1500, 0).save(obj);

    const nemo::RgbImage scene = nemo::load_image(kDemo + "/scene.png");
    const nemo::RgbImage truth = nemo::load_image(kDemo + "/truth/scene_amodal.png");
    const std::string video = (dir / "clip.avi").string();
    {
        cv::VideoWriter w(video, cv::CAP_FFMPEG, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 10,
                          cv::Size(scene.width, scene.height));
        REQUIRE(w.isOpened());
        for (size_t i = 0; i <= kShifts.size(); ++i) {
            const bool blank = i == kShifts.size();
            nemo::RgbImage f = shifted(scene, blank ? 0 : kShifts[i].first, blank ? 0 : kShifts[i].second, blank);
            cv::Mat rgb(f.height, f.width, CV_8UC3, f.pixels.data()), bgr;
            cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
            w.write(bgr);
            char name[32];
            std::snprintf(name, sizeof name, "f%02zu.png", i);
            nemo::write_png((dir / "frames" / name).string(), f.width, f.height, 3, f.pixels.data());
        }
    }
    const size_t n_frames = kShifts.size() + 1;

    SECTION("video with a fixed box: masks follow the object, pictures come out") {
        const fs::path pictures = dir / "track.mp4";
        const auto lines = track_lines("--video " + video + " --nemo " + obj + " --box " + kBox +
                                           " --out-video " + pictures.string(), dir, n_frames);
        for (size_t i = 0; i < n_frames; ++i) {
            INFO("frame " << i);
            const auto& l = lines[i];
            CHECK(l["frame"] == i);
            CHECK(l["t"].get<double>() == Approx(i / 10.0).margin(1e-3));
            REQUIRE(l["objects"].size() == 1);
            const auto& o = l["objects"][0];
            CHECK(o["box"] == nlohmann::json({66.0, 76.0, 127.0, 137.0}));
            CHECK(o["pose"].contains("ok"));
            CHECK(o["pose"]["T"].size() == 4);
            const double area = o["amodal_area"].get<double>();
            if (i < kShifts.size()) {
                const auto [dx, dy] = kShifts[i];
                const double want = truth_area(shifted(truth, dx, dy), 66, 76, 127, 137);
                INFO("amodal area " << area << ", truth " << want);
                CHECK(area > 0.7 * want);
                CHECK(area < 1.3 * want);
            } else {
                CHECK(area < 0.1 * truth_area(truth, 66, 76, 127, 137));  // no object
            }
        }
        cv::VideoCapture c(pictures.string(), cv::CAP_FFMPEG);
        REQUIRE(c.isOpened());
        size_t n = 0;
        for (cv::Mat f; c.read(f); ++n) CHECK((f.cols == scene.width && f.rows == scene.height));
        CHECK(n == n_frames);
    }

    SECTION("glob of images, two NeMOs, detection every other frame") {
        const auto lines = track_lines("--video '" + (dir / "frames").string() + "/f*.png' --nemo " + obj +
                                           " --nemo " + obj + " --detect --detect-every 2 --min-area 200 --fps 5",
                                       dir, n_frames);
        for (size_t i = 0; i < n_frames; ++i) {
            INFO("frame " << i);
            CHECK(lines[i]["t"].get<double>() == Approx(i / 5.0));
            REQUIRE(lines[i]["objects"].size() == 2);
            nlohmann::json o = lines[i]["objects"][0], o2 = lines[i]["objects"][1];
            o.erase("latency_ms");
            o2.erase("latency_ms");
            CHECK(o == o2);  // the same NeMO twice: the same answer
            if (i == 0) {  // detected: the box overlaps the object
                REQUIRE(o["box"].is_array());
                const double x0 = std::max(o["box"][0].get<double>(), 75.0), x1 = std::min(o["box"][2].get<double>(), 119.0);
                const double y0 = std::max(o["box"][1].get<double>(), 81.0), y1 = std::min(o["box"][3].get<double>(), 132.0);
                CHECK((x1 > x0 && y1 > y0 && (x1 - x0) * (y1 - y0) > 0.5 * 44 * 51));
            }
            if (i == 1) CHECK(o["box"] == lines[0]["objects"][0]["box"]);  // kept between detections
            if (i == n_frames - 1) {  // detection on the empty frame finds nothing
                CHECK(o["box"].is_null());
                CHECK(o["pose"]["reason"] == "not detected");
            }
        }
    }

    SECTION("--realtime: the newest frame only, every skipped frame counted") {
        // 40 frames at 400 fps: the clock releases the whole clip in 0.1 s, far sooner than
        // 40 frames decode, so the engine sees some of them; each line says which.
        const std::string fast = (dir / "fast.avi").string();
        constexpr int kFrames = 40;
        {
            cv::VideoWriter w(fast, cv::CAP_FFMPEG, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 400,
                              cv::Size(scene.width, scene.height));
            REQUIRE(w.isOpened());
            cv::Mat rgb(scene.height, scene.width, CV_8UC3, const_cast<uint8_t*>(scene.pixels.data())), bgr;
            cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
            for (int i = 0; i < kFrames; ++i) w.write(bgr);
        }
        const fs::path out = dir / "track.jsonl";
        const Run r = run("track --quiet --threads 1 --realtime --video " + fast + " --nemo " + obj + " --box " +
                              kBox + " --intrinsics " + kIntrinsics + " --out " + out.string(), dir);
        REQUIRE(r.status == 0);
        std::ifstream f(out);
        std::vector<nlohmann::json> lines;
        for (std::string line; std::getline(f, line);) lines.push_back(nlohmann::json::parse(line));
        REQUIRE(!lines.empty());
        CHECK(lines.size() < size_t(kFrames));
        int64_t expected = 0;
        for (const auto& l : lines) {
            // Source frames in order: this one follows the last one and the frames dropped between.
            CHECK(l["frame"].get<int64_t>() == expected + l["dropped_before"].get<int64_t>());
            expected = l["frame"].get<int64_t>() + 1;
            CHECK(l["t"].get<double>() == Approx(l["frame"].get<double>() / 400).margin(1e-3));
            for (const char* stage : {"wait", "preprocess", "backbone", "tokens", "head", "pnp", "annotate"})
                CHECK(l["stages_ms"][stage].get<double>() >= 0);
            CHECK(l["latency_ms"].get<double>() >= l["stages_ms"]["backbone"].get<double>());
        }
        CHECK(expected == kFrames);  // the last frame is always processed
    }

    SECTION("bad sources: one line, exit non-zero, no output") {
        const fs::path out = dir / "bad.jsonl", pictures = dir / "bad.avi";
        std::ofstream(dir / "junk.mp4") << std::string(4000, 'x');
        {  // the video cut short after its first 200 bytes
            std::ifstream in(video, std::ios::binary);
            std::string bytes((std::istreambuf_iterator<char>(in)), {});
            std::ofstream(dir / "cut.avi", std::ios::binary) << bytes.substr(0, 200);
        }
        const std::vector<std::pair<std::string, std::string>> cases = {
            {"--video " + (dir / "missing.avi").string(), "no such file"},
            {"--video " + (dir / "junk.mp4").string(), "cannot open as a video"},
            {"--video " + (dir / "cut.avi").string(), "video"},
            {"--video '" + (dir / "nothing*.png").string() + "'", "no file matches"},
            {"--camera 97", "camera 97 (/dev/video97): cannot open the camera"},
        };
        for (const auto& [source, phrase] : cases) {
            INFO(source);
            const Run r = run("track " + source + " --nemo " + obj + " --intrinsics " + kIntrinsics +
                                  " --out " + out.string() + " --out-video " + pictures.string(), dir);
            CHECK(r.status == 1);
            REQUIRE(r.err.size() == 1);
            CHECK(r.err[0].find(phrase) != std::string::npos);
            CHECK(!fs::exists(out));
            CHECK(!fs::exists(pictures));
        }
        size_t left = 0;
        for (const auto& e : fs::directory_iterator(dir)) left += e.path().filename().string().find(".tmp") != std::string::npos;
        CHECK(left == 0);
    }
}
