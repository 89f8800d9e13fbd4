#include "cli/video.hpp"

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <glob.h>
#include <opencv2/core/utils/logger.hpp>
#include <opencv2/imgproc.hpp>
#ifdef NEMO_HAVE_VIDEOIO
#include <opencv2/videoio.hpp>
#endif
#include <unistd.h>
#include <vector>

#include "core/error.hpp"

namespace nemo::cli {
namespace fs = std::filesystem;
namespace {

// Builds whose OpenCV lacks videoio (the aarch64 cross build) read image sequences only.
[[maybe_unused]] constexpr const char* kNoVideoio =
    "this nemo is built without OpenCV's videoio (no video files, cameras or --out-video)";

// OpenCV's backends and FFmpeg print warnings of their own on stderr; errors here are ours,
// one line. OpenCV reads OPENCV_FFMPEG_LOGLEVEL when it first uses FFmpeg (-8: quiet).
void quiet_opencv() {
    cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_SILENT);
    ::setenv("OPENCV_FFMPEG_LOGLEVEL", "-8", /*overwrite=*/0);
}

std::string lower_extension(const std::string& path) {
    std::string e = fs::path(path).extension().string();
    std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return char(std::tolower(c)); });
    return e;
}

bool is_image_file(const std::string& path) {
    const std::string e = lower_extension(path);
    return e == ".png" || e == ".jpg" || e == ".jpeg" || e == ".bmp";
}

Tensor bgr_to_tensor(const cv::Mat& bgr) {
    cv::Mat rgb;
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
    RgbImage img{rgb.cols, rgb.rows, {}};
    img.pixels.assign(rgb.data, rgb.data + rgb.total() * 3);  // cvtColor's output is continuous
    return image_to_tensor(img);
}

class ImageSequence : public FrameSource {
public:
    ImageSequence(std::string name, std::vector<std::string> files, double fps)
        : name_(std::move(name)), files_(std::move(files)), fps_(fps) {}
    bool next(Frame& f) override {
        if (next_ == files_.size()) return false;
        f.rgb = image_to_tensor(load_image(files_[next_]));
        f.time_s = double(next_) / fps_;
        ++next_;
        return true;
    }
    double fps() const override { return fps_; }
    const std::string& name() const override { return name_; }

private:
    std::string name_;
    std::vector<std::string> files_;
    double fps_;
    size_t next_ = 0;
};

#ifdef NEMO_HAVE_VIDEOIO
class Capture : public FrameSource {
public:
    // Reads the first frame now, so that a source that gives none fails before any work.
    Capture(std::string name, cv::VideoCapture cap, bool camera)
        : name_(std::move(name)), cap_(std::move(cap)), camera_(camera) {
        NEMO_CHECK(cap_.read(first_) && !first_.empty(), name_,
                   camera_ ? ": the camera gives no frames"
                           : ": no frame can be decoded (damaged or not a video)");
        const double f = cap_.get(cv::CAP_PROP_FPS);
        fps_ = f > 0 && f < 1000 ? f : 30.0;
        start_ = std::chrono::steady_clock::now();
    }
    bool next(Frame& f) override {
        cv::Mat bgr;
        if (!first_.empty()) {
            bgr = first_;
            first_.release();
        } else if (!cap_.read(bgr) || bgr.empty()) {
            return false;
        }
        f.time_s = camera_ ? std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count()
                           : cap_.get(cv::CAP_PROP_POS_MSEC) / 1000.0;
        f.rgb = bgr_to_tensor(bgr);
        return true;
    }
    double fps() const override { return fps_; }
    const std::string& name() const override { return name_; }

private:
    std::string name_;
    cv::VideoCapture cap_;
    bool camera_;
    cv::Mat first_;
    double fps_ = 30;
    std::chrono::steady_clock::time_point start_;
};

// A backend that throws on a bad source counts as one that does not open it.
template <class Source>
cv::VideoCapture open_capture(const Source& source, int api) {
    cv::VideoCapture cap;
    try {
        cap.open(source, api);
    } catch (const cv::Exception&) {
    }
    return cap;
}

#endif  // NEMO_HAVE_VIDEOIO

std::vector<std::string> glob_files(const std::string& pattern) {
    glob_t g{};
    const int rc = ::glob(pattern.c_str(), 0, nullptr, &g);
    std::vector<std::string> out;
    if (rc == 0)
        for (size_t i = 0; i < g.gl_pathc; ++i) out.push_back(g.gl_pathv[i]);
    globfree(&g);
    NEMO_CHECK(rc == 0 || rc == GLOB_NOMATCH, pattern, ": cannot expand the pattern");
    std::sort(out.begin(), out.end());
    return out;
}

}  // namespace

std::unique_ptr<FrameSource> open_video(const std::string& spec, double image_fps) {
    quiet_opencv();
    std::vector<std::string> files;
    if (spec.find_first_of("*?[") != std::string::npos) {
        for (const auto& f : glob_files(spec))
            if (fs::is_regular_file(f)) files.push_back(f);
        NEMO_CHECK(!files.empty(), spec, ": no file matches the pattern");
        return std::make_unique<ImageSequence>(spec, files, image_fps);
    }
    NEMO_CHECK(fs::exists(spec), spec, ": no such file or directory");
    if (fs::is_directory(spec)) {
        for (const auto& e : fs::directory_iterator(spec))
            if (e.is_regular_file() && is_image_file(e.path().string())) files.push_back(e.path().string());
        std::sort(files.begin(), files.end());
        NEMO_CHECK(!files.empty(), spec, ": the directory holds no PNG, JPEG or BMP images");
        return std::make_unique<ImageSequence>(spec, files, image_fps);
    }
#ifdef NEMO_HAVE_VIDEOIO
    cv::VideoCapture cap = open_capture(spec, cv::CAP_FFMPEG);
    NEMO_CHECK(cap.isOpened(), spec, ": cannot open as a video (damaged, or a format FFmpeg does not read)");
    return std::make_unique<Capture>(spec, std::move(cap), false);
#else
    throw Error(spec + ": " + kNoVideoio + "; give a directory or glob of images");
#endif
}

std::unique_ptr<FrameSource> open_camera(int index) {
    quiet_opencv();
    NEMO_CHECK(index >= 0, "--camera ", index, ": camera numbers start at 0");
    const std::string name = "camera " + std::to_string(index) + " (/dev/video" + std::to_string(index) + ")";
#ifdef NEMO_HAVE_VIDEOIO
    cv::VideoCapture cap = open_capture(index, cv::CAP_V4L2);
    NEMO_CHECK(cap.isOpened(), name, ": cannot open the camera (does it exist? is it in use?)");
    return std::make_unique<Capture>(name, std::move(cap), true);
#else
    throw Error(name + ": " + kNoVideoio);
#endif
}

#ifdef NEMO_HAVE_VIDEOIO

struct VideoSink::Impl {
    std::string path, tmp;
    int fourcc = 0;
    double fps = 30;
    cv::VideoWriter writer;
    int width = 0, height = 0;
    bool committed = false;
};

VideoSink::VideoSink(const std::string& path, double fps) : impl_(std::make_unique<Impl>()) {
    quiet_opencv();
    const std::string e = lower_extension(path);
    if (e == ".mp4" || e == ".mov")
        impl_->fourcc = cv::VideoWriter::fourcc('m', 'p', '4', 'v');
    else if (e == ".avi" || e == ".mkv")
        impl_->fourcc = cv::VideoWriter::fourcc('M', 'J', 'P', 'G');
    NEMO_CHECK(impl_->fourcc != 0, path, ": unsupported video type '", e, "' (use .mp4, .mov, .avi or .mkv)");
    const fs::path p = fs::absolute(path);
    NEMO_CHECK(fs::is_directory(p.parent_path()), path, ": directory ", p.parent_path().string(),
               " does not exist");
    impl_->path = path;
    // Same folder (rename stays atomic), same extension (FFmpeg picks the container by it).
    impl_->tmp = (p.parent_path() / (".tmp" + std::to_string(::getpid()) + "-" + p.filename().string())).string();
    impl_->fps = fps;
}

VideoSink::~VideoSink() {
    if (impl_->committed) return;
    impl_->writer.release();
    std::error_code ec;
    fs::remove(impl_->tmp, ec);
}

void VideoSink::write(const RgbImage& frame) {
    Impl& s = *impl_;
    if (!s.writer.isOpened()) {
        try {
            s.writer.open(s.tmp, cv::CAP_FFMPEG, s.fourcc, s.fps, cv::Size(frame.width, frame.height));
        } catch (const cv::Exception&) {
        }
        NEMO_CHECK(s.writer.isOpened(), s.path, ": cannot write a video of ", frame.width, " x ",
                   frame.height, " pixels");
        s.width = frame.width;
        s.height = frame.height;
    }
    NEMO_CHECK(frame.width == s.width && frame.height == s.height, s.path, ": frame ", frames_, " is ",
               frame.width, " x ", frame.height, ", the video ", s.width, " x ", s.height);
    cv::Mat rgb(frame.height, frame.width, CV_8UC3, const_cast<uint8_t*>(frame.pixels.data()));
    cv::Mat bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    s.writer.write(bgr);
    ++frames_;
}

void VideoSink::commit() {
    Impl& s = *impl_;
    NEMO_CHECK(s.writer.isOpened(), s.path, ": no frame to write");
    s.writer.release();
    std::error_code ec;
    fs::rename(s.tmp, s.path, ec);
    NEMO_CHECK(!ec, s.path, ": cannot rename the finished video into place (", ec.message(), ")");
    s.committed = true;
}

#else  // no videoio: every VideoSink is refused where it is made

struct VideoSink::Impl {};
VideoSink::VideoSink(const std::string& path, double) { throw Error(path + ": " + kNoVideoio); }
VideoSink::~VideoSink() = default;
void VideoSink::write(const RgbImage&) {}
void VideoSink::commit() {}

#endif  // NEMO_HAVE_VIDEOIO

}  // namespace nemo::cli
