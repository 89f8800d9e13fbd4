// libnemo_videoio.so: OpenCV's videoio behind cli/video_backend.hpp, loaded by nemo only
// for video files, cameras and --out-video. BGR mats in OpenCV, RGB8 bytes out of here.
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <stdexcept>

#include "cli/video_backend.hpp"

namespace nemo::cli::videoio {
namespace {

// cv::Exception's what() holds OpenCV's source path and ends in a newline; nemo prints one
// line, so only its reason crosses.
template <class F>
auto one_line(F&& f) {
    try {
        return f();
    } catch (const cv::Exception& e) {
        throw std::runtime_error(e.err);
    }
}

class CvReader final : public Reader {
public:
    explicit CvReader(cv::VideoCapture cap) : cap_(std::move(cap)) {}
    bool read(Picture& p) override {
        return one_line([&] {
            if (!cap_.read(bgr_) || bgr_.empty()) return false;
            cv::cvtColor(bgr_, rgb_, cv::COLOR_BGR2RGB);
            p.rgb.assign(rgb_.data, rgb_.data + rgb_.total() * 3);  // cvtColor's is continuous
            p.width = rgb_.cols;
            p.height = rgb_.rows;
            p.time_s = cap_.get(cv::CAP_PROP_POS_MSEC) / 1000.0;
            return true;
        });
    }
    double fps() const override { return cap_.get(cv::CAP_PROP_FPS); }

private:
    cv::VideoCapture cap_;
    cv::Mat bgr_, rgb_;
};

class CvWriter final : public Writer {
public:
    // False when the video cannot be written (a backend that throws counts as one that cannot).
    bool open(const std::string& path, const std::string& fourcc, double fps, int width,
              int height) {
        width_ = width;
        height_ = height;
        try {
            writer_.open(path, cv::CAP_FFMPEG,
                         cv::VideoWriter::fourcc(fourcc[0], fourcc[1], fourcc[2], fourcc[3]), fps,
                         cv::Size(width, height));
        } catch (const cv::Exception&) {
        }
        return writer_.isOpened();
    }
    void write(const uint8_t* rgb) override {
        one_line([&] {
            const cv::Mat in(height_, width_, CV_8UC3, const_cast<uint8_t*>(rgb));
            cv::cvtColor(in, bgr_, cv::COLOR_RGB2BGR);
            writer_.write(bgr_);
        });
    }
    void close() override {
        one_line([&] { writer_.release(); });
    }

private:
    cv::VideoWriter writer_;
    int width_ = 0, height_ = 0;
    cv::Mat bgr_;
};

// A backend that throws on a bad source counts as one that does not open it.
template <class Source>
std::unique_ptr<Reader> open_reader(const Source& source, int api) {
    cv::VideoCapture cap;
    try {
        cap.open(source, api);
    } catch (const cv::Exception&) {
    }
    return cap.isOpened() ? std::make_unique<CvReader>(std::move(cap)) : nullptr;
}

class CvBackend final : public Backend {
public:
    std::unique_ptr<Reader> open_file(const std::string& path) const override {
        return open_reader(path, cv::CAP_FFMPEG);
    }
    std::unique_ptr<Reader> open_camera(int index) const override {
        return open_reader(index, cv::CAP_V4L2);
    }
    std::unique_ptr<Writer> create(const std::string& path, const std::string& fourcc, double fps,
                                   int width, int height) const override {
        auto w = std::make_unique<CvWriter>();
        return w->open(path, fourcc, fps, width, height) ? std::move(w) : nullptr;
    }
};

}  // namespace
}  // namespace nemo::cli::videoio

extern "C" __attribute__((visibility("default"))) const nemo::cli::videoio::Backend*
nemo_videoio_backend(int interface_version) {
    static const nemo::cli::videoio::CvBackend backend;
    return interface_version == nemo::cli::videoio::kInterfaceVersion ? &backend : nullptr;
}
