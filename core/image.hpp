#pragma once
// Images in and out (libjpeg-turbo, stb_image / stb_image_write underneath), and the atomic file
// writer that every file the engine produces goes through.
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "core/tensor.hpp"

namespace nemo {

// 8-bit RGB, row-major HWC: pixel (x, y) channel c is pixels[(y * width + x) * 3 + c].
struct RgbImage {
    int width = 0, height = 0;
    std::vector<uint8_t> pixels;
};

// Decoder limits against decompression bombs: a small file may declare a huge image.
inline constexpr int kMaxImageSide = 16384;
inline constexpr int64_t kMaxImagePixels = 100'000'000;

// Loads a PNG, JPEG or BMP as RGB, the pixels Pillow's Image.open(path).convert("RGB")
// gives (the official loader's): JPEG by libjpeg-turbo with Pillow's settings (stb where
// the build has no libjpeg), PNG and BMP by stb; grey, palette and alpha converted as
// convert("RGB") does (alpha dropped, not composited; 16-bit grey clamped to 255; CMYK
// JPEG by Pillow's formula). EXIF orientation is ignored, as Pillow's open() does. stb's
// other formats are left out on purpose (see image.cpp). Throws naming the file.
RgbImage load_image(const std::string& path);
// As load_image, from encoded bytes in memory; `source` names them in errors.
RgbImage decode_image(std::span<const uint8_t> bytes, const std::string& source);

// A 16-bit single-channel PNG (as depth cameras and BOP write depth) as [H, W] floats
// raw * scale, e.g. metres with scale = metres per unit. Throws naming the file.
Tensor load_depth_png(const std::string& path, double scale);
// As load_depth_png, from the file's bytes; `source` names them in errors.
Tensor decode_depth_png(std::span<const uint8_t> bytes, const std::string& source, double scale);

// [H, W, 3] float tensor with values v / 255 in [0, 1].
Tensor image_to_tensor(const RgbImage& image);

// Writes an 8-bit PNG (channels 1..4, rows packed: stride width * channels) atomically.
void write_png(const std::string& path, int width, int height, int channels,
               const uint8_t* data);

// A file written under `<path>.tmp.<pid>` in the target's directory, then fsync'ed and
// renamed onto `path` by commit(), so readers never see a half-written file. Destroying
// it without commit() (e.g. on an exception) removes the temporary file. Errors throw
// nemo::Error naming the path.
class AtomicFile {
public:
    explicit AtomicFile(const std::string& path);
    ~AtomicFile();
    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;

    void write(const void* data, size_t bytes);
    // After commit()'s fsync the file's (then clean) pages are dropped from the page
    // cache (POSIX_FADV_DONTNEED, a hint), so that the next reader that maps it with
    // MADV_HUGEPAGE reads it from disk in 2 MiB folios rather than mapping the 4 KiB pages
    // the writes left: a large file read whole and often, such as a pre-packed one.
    void evict_on_commit() { evict_ = true; }
    void commit();
    const std::string& path() const { return path_; }

private:
    std::string path_, tmp_;
    int fd_ = -1;
    bool committed_ = false, evict_ = false;
};

}  // namespace nemo
