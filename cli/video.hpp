#pragma once
// Frames in and out for `nemo track`. In: a video file, a camera, or the images of a
// directory or of a glob pattern in name order, read on a thread of their own (read_ahead). Videos and cameras go through OpenCV's
// videoio in the module libnemo_videoio.so, loaded on first use (cli/video_backend.hpp). Out: an annotated video written to a temporary file next to the
// target and renamed onto it by commit(), so a failed run leaves no partial video.
#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "core/image.hpp"
#include "core/tensor.hpp"

namespace nemo::cli {

struct Frame {
    RgbImage rgb;
    double time_s = 0;   // video position, seconds since the first camera frame, or index / fps
    int64_t index = 0;   // the frame's number in its source, from 0
    // When a camera gave it, --realtime released it, or (every frame in order) it was taken.
    std::chrono::steady_clock::time_point captured;
    int64_t dropped = 0;  // frames of the source skipped since the one delivered before it
    std::string path;     // the image file of an image sequence; empty for videos and cameras
};

class FrameSource {
public:
    virtual ~FrameSource() = default;
    // The next frame; false at the end of the stream. Throws naming the source when a
    // frame cannot be decoded.
    virtual bool next(Frame& frame) = 0;
    virtual double fps() const = 0;  // for the output video
    virtual const std::string& name() const = 0;
    virtual bool is_camera() const { return false; }
    // An image sequence's files in order; empty for videos and cameras.
    virtual std::vector<std::string> files() const { return {}; }
};

// A directory (its PNG/JPEG/BMP images), a glob pattern (contains *, ? or [), or a video
// file. Images carry time stamps index / image_fps. Throws one clear line when there is
// nothing to read: no such file, no images, a video no frame of which decodes.
std::unique_ptr<FrameSource> open_video(const std::string& spec, double image_fps);
// Depth frames paired with an image sequence's colour frames by name (rgb/000123.png with
// depth/000123.png, as RGB-D recorders and BOP scenes lay them out): the PNGs of a directory
// or a glob pattern.
class DepthFrames {
public:
    // Throws naming `spec` when it holds no PNG.
    explicit DepthFrames(const std::string& spec);
    // The depth file whose name (without extension) is the colour file's; empty if none.
    std::string find(const std::string& colour_path) const;
    // Where a colour file's depth frame would be, for messages.
    std::string expected(const std::string& colour_path) const;

private:
    std::string spec_;
    std::map<std::string, std::string> by_stem_;
};

// Camera N (V4L2 /dev/videoN); throws when it cannot be opened or gives no frame.
std::unique_ptr<FrameSource> open_camera(int index);

// How frames reach the engine. Every frame in order (files by default): a reader thread
// keeps up to two decoded frames ahead. The newest frame only (cameras; files with
// --realtime, released by the clock at their time stamps as a camera would): a capture
// thread reads on and keeps the last frame; a frame replaced before it was taken is
// dropped and counted in the next one's `dropped`.
enum class Delivery { every_frame, newest_frame };
// Reads `source` on its own thread from now on (an error there is thrown by next()).
std::unique_ptr<FrameSource> read_ahead(std::unique_ptr<FrameSource> source, Delivery delivery,
                                        bool realtime);

class VideoSink {
public:
    // .mp4 / .mov (MPEG-4 part 2) or .avi / .mkv (Motion JPEG); others are refused here.
    VideoSink(const std::string& path, double fps);
    ~VideoSink();
    VideoSink(const VideoSink&) = delete;
    VideoSink& operator=(const VideoSink&) = delete;
    // Opens the video at the first frame's size; every frame must have that size.
    void write(const RgbImage& frame);
    int frames() const { return frames_; }
    void commit();

private:
    struct Impl;
    std::unique_ptr<Impl> impl_;
    int frames_ = 0;
};

}  // namespace nemo::cli
