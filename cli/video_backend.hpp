#pragma once
// What nemo and its video module libnemo_videoio.so (cli/videoio/backend.cpp) share. The
// module holds OpenCV's videoio, whose ~240 libraries (FFmpeg, GStreamer, ...) would slow
// every command's start; nemo dlopen()s it only for a video file, a camera or --out-video
// (cli/video.cpp). Plain C++ types only, so the module needs no nemo symbols: it converts
// between OpenCV and RGB8 bytes (rows of width * 3, no padding); names, checks and messages
// are nemo's. Reads, writes and close() throw std::runtime_error with OpenCV's one-line reason.
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace nemo::cli::videoio {

inline constexpr char kModuleFile[] = "libnemo_videoio.so";
inline constexpr char kEntryPoint[] = "nemo_videoio_backend";
// Raised when this interface changes, so that a stale installed module is refused, not run.
inline constexpr int kInterfaceVersion = 1;

struct Picture {
    std::vector<uint8_t> rgb;
    int width = 0, height = 0;
    double time_s = 0;  // position in the stream
};

class Reader {
public:
    virtual ~Reader() = default;
    // The next frame; false at the end of the stream or when no further frame decodes.
    virtual bool read(Picture& frame) = 0;
    virtual double fps() const = 0;  // as the stream states it: 0 or nonsense when it does not
};

class Writer {
public:
    virtual ~Writer() = default;
    virtual void write(const uint8_t* rgb) = 0;  // a frame of the size given to create()
    virtual void close() = 0;                    // finishes the file; no frame after it
};

class Backend {
public:
    // nullptr when no backend opens the file (FFmpeg) or the camera (V4L2 /dev/videoN).
    virtual std::unique_ptr<Reader> open_file(const std::string& path) const = 0;
    virtual std::unique_ptr<Reader> open_camera(int index) const = 0;
    // fourcc: the codec's four characters ("mp4v", "MJPG"); FFmpeg picks the container by
    // the path's extension. nullptr when the video cannot be written.
    virtual std::unique_ptr<Writer> create(const std::string& path, const std::string& fourcc,
                                           double fps, int width, int height) const = 0;

protected:
    ~Backend() = default;
};

}  // namespace nemo::cli::videoio

// The module's one export: its backend, alive while the process runs (nemo never unloads
// the module); nullptr when the module was built for another kInterfaceVersion.
extern "C" const nemo::cli::videoio::Backend* nemo_videoio_backend(int interface_version);
