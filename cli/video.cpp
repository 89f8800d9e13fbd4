#include "cli/video.hpp"

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <exception>
#include <mutex>
#include <optional>
#include <thread>
#include <cstdlib>
#include <dlfcn.h>
#include <filesystem>
#include <opencv2/core/utils/logger.hpp>
#include <unistd.h>
#include <vector>

#include "cli/common.hpp"
#include "cli/option_values.hpp"
#include "cli/video_backend.hpp"
#include "core/error.hpp"

namespace nemo::cli {
namespace fs = std::filesystem;
namespace {

// Builds whose OpenCV lacks videoio (the aarch64 cross build) read image sequences only.
[[maybe_unused]] constexpr const char* kNoVideoio =
    "this nemo is built without OpenCV's videoio (no video files, cameras or --out-video)";

// nemo links no videoio, whose libraries would slow every command's start: the module that
// holds it is loaded when `what` (a video file, a camera, --out-video) first needs it. It
// lies next to this binary in a build tree, else where install() puts it (NEMO_VIDEOIO_DIR,
// relative to the binary's folder). Loaded modules stay loaded, so a second call costs nothing.
const videoio::Backend& backend(const std::string& what) {
#ifdef NEMO_HAVE_VIDEOIO
    const fs::path bin = executable_dir();
    NEMO_CHECK(!bin.empty(), what,
               ": cannot find nemo's folder (/proc/self/exe), where its video module lies");
    std::string errors;
    const fs::path installed = bin / NEMO_VIDEOIO_DIR / videoio::kModuleFile;
    for (const fs::path& p : {bin / videoio::kModuleFile, installed.lexically_normal()}) {
        if (void* module = ::dlopen(p.c_str(), RTLD_NOW | RTLD_LOCAL)) {
            const auto entry = reinterpret_cast<decltype(&nemo_videoio_backend)>(
                ::dlsym(module, videoio::kEntryPoint));
            NEMO_CHECK(entry, what, ": ", p.string(), " is not nemo's video module (no ",
                       videoio::kEntryPoint, ")");
            const videoio::Backend* b = entry(videoio::kInterfaceVersion);
            NEMO_CHECK(b, what, ": ", p.string(), " is the video module of another nemo version");
            return *b;
        }
        errors += (errors.empty() ? "" : "; ") + std::string(::dlerror());
        if (fs::exists(p)) break;  // there but broken (a library it needs is missing): say so
    }
    fail(what, ": cannot load nemo's video module (video files, cameras, --out-video): ", errors);
#else
    throw Error(what + ": " + kNoVideoio);
#endif
}

// The module's reads and writes throw with OpenCV's reason; the message names the file.
template <class F>
auto naming(const std::string& what, F&& f) {
    try {
        return f();
    } catch (const std::runtime_error& e) {
        fail(what, ": ", e.what());
    }
}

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

class ImageSequence : public FrameSource {
public:
    ImageSequence(std::string name, std::vector<std::string> files, double fps)
        : name_(std::move(name)), files_(std::move(files)), fps_(fps) {}
    bool next(Frame& f) override {
        if (next_ == files_.size()) return false;
        f.rgb = load_image(files_[next_]);
        f.time_s = double(next_) / fps_;
        f.index = int64_t(next_);
        f.path = files_[next_];
        f.captured = std::chrono::steady_clock::now();
        ++next_;
        return true;
    }
    double fps() const override { return fps_; }
    const std::string& name() const override { return name_; }
    std::vector<std::string> files() const override { return files_; }

private:
    std::string name_;
    std::vector<std::string> files_;
    double fps_;
    size_t next_ = 0;
};

class Capture : public FrameSource {
public:
    // Reads the first frame now, so that a source that gives none fails before any work.
    Capture(std::string name, std::unique_ptr<videoio::Reader> reader, bool camera)
        : name_(std::move(name)), reader_(std::move(reader)), camera_(camera) {
        NEMO_CHECK(read(first_), name_,
                   camera_ ? ": the camera gives no frames"
                           : ": no frame can be decoded (damaged or not a video)");
        have_first_ = true;
        const double f = reader_->fps();
        fps_ = f > 0 && f < 1000 ? f : 30.0;
        start_ = std::chrono::steady_clock::now();
    }
    bool next(Frame& f) override {
        videoio::Picture p;
        if (have_first_) {
            p = std::move(first_);
            have_first_ = false;
        } else if (!read(p)) {
            return false;
        }
        f.captured = std::chrono::steady_clock::now();
        f.time_s = camera_ ? std::chrono::duration<double>(f.captured - start_).count() : p.time_s;
        f.rgb = RgbImage{p.width, p.height, std::move(p.rgb)};
        f.index = read_++;
        return true;
    }
    double fps() const override { return fps_; }
    const std::string& name() const override { return name_; }
    bool is_camera() const override { return camera_; }

private:
    bool read(videoio::Picture& p) {
        return naming(name_, [&] { return reader_->read(p); });
    }

    std::string name_;
    std::unique_ptr<videoio::Reader> reader_;
    bool camera_;
    videoio::Picture first_;
    bool have_first_ = false;
    double fps_ = 30;
    std::chrono::steady_clock::time_point start_;
    int64_t read_ = 0;
};

// A source read on its own thread (see Delivery). The frames go through a queue of at most
// two (every frame: the reader waits for room) or one (newest frame: a new frame replaces
// the one waiting, which is counted as dropped).
class ReadAhead : public FrameSource {
public:
    ReadAhead(std::unique_ptr<FrameSource> source, Delivery delivery, bool realtime)
        : source_(std::move(source)), newest_(delivery == Delivery::newest_frame), realtime_(realtime) {
        thread_ = std::thread([this] { run(); });
    }
    ~ReadAhead() override {
        {
            std::lock_guard<std::mutex> l(m_);
            stop_ = true;
        }
        changed_.notify_all();
        thread_.join();
    }
    bool next(Frame& f) override {
        std::unique_lock<std::mutex> l(m_);
        changed_.wait(l, [&] { return !queue_.empty() || done_; });
        if (queue_.empty()) {
            if (error_) std::rethrow_exception(error_);
            return false;
        }
        f = std::move(queue_.front());
        queue_.pop_front();
        // Read ahead of time, a frame of a file in order counts from when it is taken.
        if (!newest_) f.captured = std::chrono::steady_clock::now();
        changed_.notify_all();
        return true;
    }
    double fps() const override { return source_->fps(); }
    const std::string& name() const override { return source_->name(); }
    bool is_camera() const override { return source_->is_camera(); }
    std::vector<std::string> files() const override { return source_->files(); }

private:
    void run() {
        try {
            using clock = std::chrono::steady_clock;
            const clock::time_point start = clock::now();
            std::optional<double> first_time;
            for (Frame f; source_->next(f);) {
                std::unique_lock<std::mutex> l(m_);
                if (realtime_) {  // released at its time stamp, as a camera would give it
                    if (!first_time) first_time = f.time_s;
                    const auto due = start + std::chrono::duration_cast<clock::duration>(
                                                 std::chrono::duration<double>(f.time_s - *first_time));
                    if (changed_.wait_until(l, due, [&] { return stop_; })) return;
                    f.captured = clock::now();
                }
                f.dropped = newest_ && !queue_.empty() ? queue_.front().dropped + 1 : 0;
                if (newest_) {
                    queue_.clear();
                } else {
                    changed_.wait(l, [&] { return queue_.size() < 2 || stop_; });
                }
                if (stop_) return;
                queue_.push_back(std::move(f));
                changed_.notify_all();
            }
        } catch (...) {
            std::lock_guard<std::mutex> l(m_);
            error_ = std::current_exception();
        }
        std::lock_guard<std::mutex> l(m_);
        done_ = true;
        changed_.notify_all();
    }

    std::unique_ptr<FrameSource> source_;
    const bool newest_, realtime_;
    std::mutex m_;
    std::condition_variable changed_;
    std::deque<Frame> queue_;
    bool stop_ = false, done_ = false;
    std::exception_ptr error_;
    std::thread thread_;  // last: started once the members above exist
};

// The files of a glob pattern, or the images (`is_image`) of a directory, in name order;
// nullopt when `spec` is neither (a video file). Throws when nothing matches.
std::optional<std::vector<std::string>> sequence_files(const std::string& spec, bool (*is_image)(const std::string&)) {
    std::vector<std::string> files;
    if (is_glob_pattern(spec)) {
        for (const auto& f : glob_files(spec))
            if (fs::is_regular_file(f)) files.push_back(f);
        NEMO_CHECK(!files.empty(), spec, ": no file matches the pattern");
        return files;
    }
    NEMO_CHECK(fs::exists(spec), spec, ": no such file or directory");
    if (!fs::is_directory(spec)) return std::nullopt;
    for (const auto& e : fs::directory_iterator(spec))
        if (e.is_regular_file() && is_image(e.path().string())) files.push_back(e.path().string());
    std::sort(files.begin(), files.end());
    NEMO_CHECK(!files.empty(), spec, is_image == is_image_file ? ": the directory holds no PNG, JPEG or BMP images"
                                                               : ": the directory holds no PNG images");
    return files;
}

bool is_png(const std::string& path) { return lower_extension(path) == ".png"; }

}  // namespace

std::unique_ptr<FrameSource> open_video(const std::string& spec, double image_fps) {
    quiet_opencv();
    if (auto files = sequence_files(spec, is_image_file))
        return std::make_unique<ImageSequence>(spec, std::move(*files), image_fps);
    std::unique_ptr<videoio::Reader> reader = backend(spec).open_file(spec);
    NEMO_CHECK(reader, spec, ": cannot open as a video (damaged, or a format FFmpeg does not read)");
    return std::make_unique<Capture>(spec, std::move(reader), false);
}

DepthFrames::DepthFrames(const std::string& spec) : spec_(spec) {
    const auto files = sequence_files(spec, is_png);
    NEMO_CHECK(files, "--depth ", spec, ": not a directory or glob pattern of 16-bit PNGs");
    for (const std::string& f : *files) by_stem_.emplace(fs::path(f).stem().string(), f);
}

std::string DepthFrames::find(const std::string& colour_path) const {
    const auto it = by_stem_.find(fs::path(colour_path).stem().string());
    return it == by_stem_.end() ? std::string() : it->second;
}

std::string DepthFrames::expected(const std::string& colour_path) const {
    const std::string name = fs::path(colour_path).stem().string() + ".png";
    return is_glob_pattern(spec_) ? name + " matching " + spec_ : (fs::path(spec_) / name).string();
}

std::unique_ptr<FrameSource> read_ahead(std::unique_ptr<FrameSource> source, Delivery delivery,
                                        bool realtime) {
    return std::make_unique<ReadAhead>(std::move(source), delivery, realtime);
}

std::unique_ptr<FrameSource> open_camera(int index) {
    quiet_opencv();
    NEMO_CHECK(index >= 0, "--camera ", index, ": camera numbers start at 0");
    const std::string name = "camera " + std::to_string(index) + " (/dev/video" + std::to_string(index) + ")";
    std::unique_ptr<videoio::Reader> reader = backend(name).open_camera(index);
    NEMO_CHECK(reader, name, ": cannot open the camera (does it exist? is it in use?)");
    return std::make_unique<Capture>(name, std::move(reader), true);
}

struct VideoSink::Impl {
    const videoio::Backend* backend = nullptr;
    std::string path, tmp, fourcc;
    double fps = 30;
    std::unique_ptr<videoio::Writer> writer;
    int width = 0, height = 0;
    bool committed = false;
};

VideoSink::VideoSink(const std::string& path, double fps) : impl_(std::make_unique<Impl>()) {
    quiet_opencv();
    const std::string e = lower_extension(path);
    if (e == ".mp4" || e == ".mov")
        impl_->fourcc = "mp4v";  // MPEG-4 part 2
    else if (e == ".avi" || e == ".mkv")
        impl_->fourcc = "MJPG";
    NEMO_CHECK(!impl_->fourcc.empty(), path, ": unsupported video type '", e, "' (use .mp4, .mov, .avi or .mkv)");
    const fs::path p = fs::absolute(path);
    NEMO_CHECK(fs::is_directory(p.parent_path()), path, ": directory ", p.parent_path().string(),
               " does not exist");
    impl_->path = path;
    // Same folder (rename stays atomic), same extension (FFmpeg picks the container by it).
    impl_->tmp = (p.parent_path() / (".tmp" + std::to_string(::getpid()) + "-" + p.filename().string())).string();
    impl_->fps = fps;
    impl_->backend = &backend(path);  // before any work, so that a missing module fails early
}

VideoSink::~VideoSink() {
    if (impl_->committed) return;
    impl_->writer.reset();
    std::error_code ec;
    fs::remove(impl_->tmp, ec);
}

void VideoSink::write(const RgbImage& frame) {
    Impl& s = *impl_;
    if (!s.writer) {
        s.writer = s.backend->create(s.tmp, s.fourcc, s.fps, frame.width, frame.height);
        NEMO_CHECK(s.writer, s.path, ": cannot write a video of ", frame.width, " x ",
                   frame.height, " pixels");
        s.width = frame.width;
        s.height = frame.height;
    }
    NEMO_CHECK(frame.width == s.width && frame.height == s.height, s.path, ": frame ", frames_, " is ",
               frame.width, " x ", frame.height, ", the video ", s.width, " x ", s.height);
    naming(s.path, [&] { s.writer->write(frame.pixels.data()); });
    ++frames_;
}

void VideoSink::commit() {
    Impl& s = *impl_;
    NEMO_CHECK(s.writer, s.path, ": no frame to write");
    naming(s.path, [&] { s.writer->close(); });
    std::error_code ec;
    fs::rename(s.tmp, s.path, ec);
    NEMO_CHECK(!ec, s.path, ": cannot rename the finished video into place (", ec.message(), ")");
    s.committed = true;
}

}  // namespace nemo::cli
