#include "core/image.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstring>
#include <fstream>

#include "core/error.hpp"

#if NEMO_WITH_LIBJPEG
#include <csetjmp>
#include <cstdio>
// clang-format off: jpeglib.h needs <cstdio> first
#include <jpeglib.h>
#include <jerror.h>
// clang-format on
#endif

// Only the formats we need: stb_image's other decoders (GIF, PSD, PIC, HDR, PNM, TGA)
// have known memory-safety bugs in the Debian version, and a damaged file must not
// crash the engine. JPEG goes to libjpeg-turbo where the build has it (the decoder
// Pillow and OpenCV use, so pixels match the official loader's), else to stb.
#define STBI_ONLY_PNG
#if !NEMO_WITH_LIBJPEG
#define STBI_ONLY_JPEG
#endif
#define STBI_ONLY_BMP
#define STB_IMAGE_IMPLEMENTATION
#define STB_IMAGE_WRITE_IMPLEMENTATION
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
#pragma GCC diagnostic ignored "-Wunused-but-set-variable"
#pragma GCC diagnostic ignored "-Wsign-compare"
#include <stb_image.h>
#include <stb_image_write.h>
#pragma GCC diagnostic pop

namespace nemo {

namespace {

#if !NEMO_WITH_LIBJPEG
// stb_image's JPEG decoder (Debian's 2022 snapshot) writes out of bounds on Huffman
// tables with more than 256 symbols (nothings/stb#1289) and indexes its tables with
// symbol sizes it never checks. Walk the markers the way stb does, tolerating what it
// tolerates (junk before a marker, fill bytes, entropy-coded data after SOS), and
// reject tables no valid 8-bit JPEG has: > 256 codes, DC sizes > 11, AC sizes > 10.
// Returns an empty string when the file may go to stb, else the reason.
std::string jpeg_table_problem(std::span<const uint8_t> b) {
    size_t p = 0;
    const auto at = [&](size_t i) -> int { return i < b.size() ? b[i] : 0; };  // stb reads 0 past EOF
    while (p < b.size()) {
        while (p < b.size() && b[p] != 0xFF) ++p;  // junk
        while (p < b.size() && b[p] == 0xFF) ++p;  // fill bytes
        if (p >= b.size()) break;
        const int m = b[p++];
        if (m == 0xD9) break;                                   // EOI
        if (m == 0x01 || (m >= 0xD0 && m <= 0xD8)) continue;  // RSTn, SOI: no length
        const int len = at(p) << 8 | at(p + 1);
        if (m == 0xC4) {
            long rest = long(len) - 2;
            size_t q = p + 2;
            while (rest > 0) {
                const int tc = at(q) >> 4, th = at(q) & 15;
                if (tc > 1 || th > 3) return "";  // stb rejects the table itself
                int n = 0;
                for (int i = 0; i < 16; ++i) n += at(q + 1 + size_t(i));
                if (n > 256) return "Huffman table with more than 256 codes";
                for (int i = 0; i < n; ++i) {
                    const int v = at(q + 17 + size_t(i));
                    if (tc == 0 ? v > 11 : (v & 15) > 10) return "Huffman symbol out of range";
                }
                q += 17 + size_t(n);
                rest -= 17 + n;
            }
        }
        p += size_t(len);
        if (m == 0xDA) {  // entropy-coded data: up to the next marker that is not RSTn
            while (p + 1 < b.size() &&
                   !(b[p] == 0xFF && b[p + 1] != 0 && b[p + 1] != 0xFF &&
                     !(b[p + 1] >= 0xD0 && b[p + 1] <= 0xD7)))
                ++p;
        }
    }
    return "";
}
#endif

// stb hands a null buffer to memcpy for an empty IDAT chunk that comes before any image
// data (undefined behaviour, found by fuzzing). Empty chunks add no data, so a copy
// without them decodes the same. Returns that copy, or nothing when there are none.
std::vector<uint8_t> png_without_empty_idat(std::span<const uint8_t> b) {
    static const uint8_t kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    if (b.size() < 8 || std::memcmp(b.data(), kSignature, 8) != 0) return {};
    std::vector<std::pair<size_t, size_t>> drop;  // [begin, end) of each empty IDAT chunk
    for (size_t p = 8; p + 12 <= b.size();) {
        const uint64_t len = uint64_t(b[p]) << 24 | b[p + 1] << 16 | b[p + 2] << 8 | b[p + 3];
        if (len == 0 && std::memcmp(&b[p + 4], "IDAT", 4) == 0) drop.emplace_back(p, p + 12);
        if (len > b.size() - p - 12) break;
        p += 12 + size_t(len);
    }
    if (drop.empty()) return {};
    std::vector<uint8_t> out;
    size_t from = 0;
    for (const auto& [begin, end] : drop) {
        out.insert(out.end(), b.begin() + std::ptrdiff_t(from), b.begin() + std::ptrdiff_t(begin));
        from = end;
    }
    out.insert(out.end(), b.begin() + std::ptrdiff_t(from), b.end());
    return out;
}

// stb sizes its IDAT buffer from the chunk lengths a PNG declares, before reading them:
// a 59-byte file whose chunk declares 1 GiB made it allocate 2 GiB (found by fuzzing).
// Every chunk must fit in the file, so the IDAT data stb gathers is bounded by its size.
// Returns an empty string when the chunk lengths are possible, else the reason.
std::string png_chunk_problem(std::span<const uint8_t> b) {
    static const uint8_t kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    if (b.size() < 8 || std::memcmp(b.data(), kSignature, 8) != 0) return "";
    for (size_t p = 8; p + 8 <= b.size();) {
        const uint64_t len = uint64_t(b[p]) << 24 | b[p + 1] << 16 | b[p + 2] << 8 | b[p + 3];
        const std::string type(reinterpret_cast<const char*>(&b[p + 4]), 4);
        if (type == "IEND") break;
        if (len > b.size() - p - 8)  // data and CRC past the end (a missing CRC stb tolerates)
            return "chunk " + type + " declares " + std::to_string(len) + " bytes, past the end of the file";
        p += 12 + size_t(len);
    }
    return "";
}

void check_size(int w, int h, const std::string& source) {
    NEMO_CHECK(w > 0 && h > 0, "image ", source, ": zero size (", w, " x ", h, ")");
    NEMO_CHECK(w <= kMaxImageSide && h <= kMaxImageSide && int64_t(w) * h <= kMaxImagePixels,
               "image ", source, ": ", w, " x ", h, " pixels exceeds the limit (", kMaxImageSide,
               " per side, ", kMaxImagePixels, " pixels)");
}

// The checks every decode runs before stb allocates: the size limits and the workarounds
// above. Returns the bytes to decode (maybe a cleaned copy in `storage`) and the size.
std::span<const uint8_t> checked_header(std::span<const uint8_t> bytes, const std::string& source,
                                        std::vector<uint8_t>& storage, int& w, int& h, int& c) {
    NEMO_CHECK(!bytes.empty(), "image ", source, ": file is empty");
    NEMO_CHECK(bytes.size() <= size_t(INT_MAX), "image ", source, ": file too large (",
               bytes.size(), " bytes)");
#if !NEMO_WITH_LIBJPEG
    // Before any stb call: stbi_info already parses the tables.
    if (bytes[0] == 0xFF) {  // what stb takes for a JPEG (it skips fill bytes before SOI)
        const std::string why = jpeg_table_problem(bytes);
        NEMO_CHECK(why.empty(), "image ", source, ": corrupt JPEG (", why, ")");
    }
#endif
    const std::string png = png_chunk_problem(bytes);
    NEMO_CHECK(png.empty(), "image ", source, ": corrupt PNG (", png, ")");
    storage = png_without_empty_idat(bytes);
    if (!storage.empty()) bytes = storage;
    // The header first: refuse absurd sizes before the decoder allocates for them.
    if (!stbi_info_from_memory(bytes.data(), int(bytes.size()), &w, &h, &c))
        fail("image ", source, ": not a readable image (", stbi_failure_reason(), ")");
    check_size(w, h, source);
    return bytes;
}

#if NEMO_WITH_LIBJPEG
// libjpeg reports errors by calling error_exit, which must not return: it jumps back into
// run_jpeg. Everything the jump crosses is libjpeg's C code, and what run_jpeg fills
// lives in the caller, so no C++ object is skipped or left half-updated.
struct JpegJob {
    jpeg_decompress_struct cinfo{};
    jpeg_error_mgr err{};
    std::jmp_buf jump;
    bool truncated = false;
    char message[JMSG_LENGTH_MAX] = {};
};

[[noreturn]] void jpeg_on_error(j_common_ptr c) {
    JpegJob* job = static_cast<JpegJob*>(c->client_data);
    (*c->err->format_message)(c, job->message);
    std::longjmp(job->jump, 1);
}

// Warnings are not printed. Pillow decodes through them, except running out of data:
// "image file is truncated", so that one fails here too.
void jpeg_on_message(j_common_ptr c, int level) {
    if (level < 0 && c->err->msg_code == JWRN_JPEG_EOF)
        static_cast<JpegJob*>(c->client_data)->truncated = true;
}

// Pillow's CMYK -> RGB (Convert.c cmyk2rgb) on its "CMYK;I" pixels, the inverted values
// it assumes every CMYK JPEG stores (Adobe's convention): channel = k - k * (255 - raw) / 255
// with its rounded x * y / 255, raw the decoder's C, M or Y and k its K.
uint8_t pil_cmyk_channel(int raw, int k) {
    const int t = (255 - raw) * k + 128;
    return uint8_t(std::clamp(k - (((t >> 8) + t) >> 8), 0, 255));
}

// Decodes as Pillow's JPEG plugin does: libjpeg's defaults (JDCT_ISLOW, fancy upsampling,
// no scaling), output colour space RGB, grey or CMYK by the component count, then
// convert("RGB"). Returns false with job.message set on failure.
bool run_jpeg(JpegJob& job, std::span<const uint8_t> bytes, RgbImage& out,
              std::vector<uint8_t>& row, const std::string& source) {
    if (setjmp(job.jump)) return false;
    jpeg_decompress_struct& ci = job.cinfo;
    ci.err = jpeg_std_error(&job.err);
    job.err.error_exit = jpeg_on_error;
    job.err.emit_message = jpeg_on_message;
    ci.client_data = &job;
    jpeg_create_decompress(&ci);
    jpeg_mem_src(&ci, bytes.data(), static_cast<unsigned long>(bytes.size()));
    jpeg_read_header(&ci, TRUE);
    check_size(int(ci.image_width), int(ci.image_height), source);
    const int n = ci.num_components;
    if (n != 1 && n != 3 && n != 4) {
        std::snprintf(job.message, sizeof job.message, "%d colour components", n);
        return false;
    }
    ci.out_color_space = n == 1 ? JCS_GRAYSCALE : n == 3 ? JCS_RGB : JCS_CMYK;
    jpeg_start_decompress(&ci);
    const size_t w = ci.output_width, h = ci.output_height, c = size_t(ci.output_components);
    out.width = int(w);
    out.height = int(h);
    out.pixels.resize(w * h * 3);
    row.resize(w * c);
    while (ci.output_scanline < h) {
        uint8_t* dst = out.pixels.data() + size_t(ci.output_scanline) * w * 3;
        JSAMPROW rows[1] = {c == 3 ? dst : row.data()};
        if (jpeg_read_scanlines(&ci, rows, 1) != 1 || job.truncated) break;
        for (size_t x = 0; c != 3 && x < w; ++x)
            for (size_t k = 0; k < 3; ++k)
                dst[x * 3 + k] = c == 1 ? row[x] : pil_cmyk_channel(row[x * 4 + k], row[x * 4 + 3]);
    }
    if (job.truncated) {
        std::snprintf(job.message, sizeof job.message, "truncated");
        return false;
    }
    jpeg_finish_decompress(&ci);
    return true;
}

RgbImage decode_jpeg(std::span<const uint8_t> bytes, const std::string& source) {
    NEMO_CHECK(bytes.size() <= size_t(INT_MAX), "image ", source, ": file too large (",
               bytes.size(), " bytes)");
    JpegJob job;
    // Also when check_size or an allocation throws (jpeg_destroy accepts a struct never created).
    struct Destroy {
        JpegJob& job;
        ~Destroy() { jpeg_destroy_decompress(&job.cinfo); }
    } destroy{job};
    RgbImage out;
    std::vector<uint8_t> row;
    if (!run_jpeg(job, bytes, out, row, source))
        fail("image ", source, ": cannot decode JPEG (", job.message, ")");
    return out;
}
#endif

std::vector<uint8_t> read_file_bytes(const std::string& path) {
    struct stat st {};
    NEMO_CHECK(::stat(path.c_str(), &st) == 0, "image ", path, ": cannot open (",
               std::strerror(errno), ")");
    NEMO_CHECK(S_ISREG(st.st_mode), "image ", path, ": not a regular file");
    std::ifstream in(path, std::ios::binary);
    NEMO_CHECK(in, "image ", path, ": cannot open (", std::strerror(errno), ")");
    std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)),
                               std::istreambuf_iterator<char>());
    NEMO_CHECK(!in.bad(), "image ", path, ": read error");
    return bytes;
}

}  // namespace

RgbImage decode_image(std::span<const uint8_t> bytes, const std::string& source) {
#if NEMO_WITH_LIBJPEG
    if (bytes.size() >= 2 && bytes[0] == 0xFF && bytes[1] == 0xD8) return decode_jpeg(bytes, source);
#endif
    std::vector<uint8_t> storage;
    int w = 0, h = 0, c = 0;
    bytes = checked_header(bytes, source, storage, w, h, c);
    const int len = int(bytes.size());
    RgbImage img;
    img.width = w;
    img.height = h;
    img.pixels.resize(size_t(w) * size_t(h) * 3);
    // IHDR's bit depth and colour type (bytes 24, 25 of a PNG): 16-bit grey, with or without
    // a tRNS chunk. Pillow opens it as 32-bit integers ("I") and convert("RGB") clamps them
    // to 0..255; stb's 8-bit reading would keep the high byte instead.
    if (bytes.size() > 25 && std::memcmp(bytes.data() + 1, "PNG", 3) == 0 && bytes[24] == 16 &&
        bytes[25] == 0) {
        stbi_us* px = stbi_load_16_from_memory(bytes.data(), len, &w, &h, &c, 1);
        if (!px) fail("image ", source, ": cannot decode (", stbi_failure_reason(), ")");
        for (size_t i = 0; i < size_t(w) * size_t(h); ++i)
            std::memset(&img.pixels[i * 3], std::min<int>(px[i], 255), 3);
        stbi_image_free(px);
        return img;
    }
    stbi_uc* px = stbi_load_from_memory(bytes.data(), len, &w, &h, &c, 3);
    if (!px) fail("image ", source, ": cannot decode (", stbi_failure_reason(), ")");
    std::memcpy(img.pixels.data(), px, img.pixels.size());
    stbi_image_free(px);
    return img;
}

RgbImage load_image(const std::string& path) { return decode_image(read_file_bytes(path), path); }

Tensor load_depth_png(const std::string& path, double scale) {
    return decode_depth_png(read_file_bytes(path), path, scale);
}

Tensor decode_depth_png(std::span<const uint8_t> raw, const std::string& path, double scale) {
    NEMO_CHECK(std::isfinite(scale) && scale > 0, "depth image ", path, ": scale must be positive, is ",
               scale);
    std::vector<uint8_t> storage;
    int w = 0, h = 0, c = 0;
    const std::span<const uint8_t> bytes = checked_header(raw, path, storage, w, h, c);
    // stb would widen 8-bit values to 16 bits (x 257), which is no depth unit.
    const bool is16 = stbi_is_16_bit_from_memory(bytes.data(), int(bytes.size()));
    NEMO_CHECK(is16 && c == 1, "depth image ", path, ": expected a 16-bit single-channel PNG, it has ",
               c, " channel(s) of ", is16 ? 16 : 8, " bits");
    stbi_us* px = stbi_load_16_from_memory(bytes.data(), int(bytes.size()), &w, &h, &c, 1);
    if (!px) fail("depth image ", path, ": cannot decode (", stbi_failure_reason(), ")");
    Tensor t = Tensor::empty({h, w});
    for (int64_t i = 0; i < int64_t(w) * h; ++i) t.data()[i] = float(double(px[i]) * scale);
    stbi_image_free(px);
    return t;
}

Tensor image_to_tensor(const RgbImage& image) {
    NEMO_CHECK(image.width > 0 && image.height > 0 &&
                   image.pixels.size() == size_t(image.width) * size_t(image.height) * 3,
               "image_to_tensor: ", image.width, " x ", image.height, " image holds ",
               image.pixels.size(), " bytes, expected width * height * 3");
    Tensor t = Tensor::empty({image.height, image.width, 3});
    float* dst = t.data();
    for (size_t i = 0; i < image.pixels.size(); ++i) dst[i] = float(image.pixels[i]) / 255.0f;
    return t;
}

void write_png(const std::string& path, int width, int height, int channels,
               const uint8_t* data) {
    NEMO_CHECK(width > 0 && height > 0 && channels >= 1 && channels <= 4 && data,
               "write_png ", path, ": bad image ", width, " x ", height, " x ", channels);
    std::vector<uint8_t> encoded;
    auto append = [](void* ctx, void* bytes, int n) {
        auto* out = static_cast<std::vector<uint8_t>*>(ctx);
        out->insert(out->end(), static_cast<uint8_t*>(bytes), static_cast<uint8_t*>(bytes) + n);
    };
    if (!stbi_write_png_to_func(append, &encoded, width, height, channels, data,
                                width * channels))
        fail("write_png ", path, ": PNG encoding failed");
    AtomicFile file(path);
    file.write(encoded.data(), encoded.size());
    file.commit();
}

AtomicFile::AtomicFile(const std::string& path)
    : path_(path), tmp_(path + ".tmp." + std::to_string(::getpid())) {
    fd_ = ::open(tmp_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    NEMO_CHECK(fd_ >= 0, "cannot write ", path, ": cannot create ", tmp_, " (",
               std::strerror(errno), "; does the directory exist and is it writable?)");
}

AtomicFile::~AtomicFile() {
    if (committed_) return;
    if (fd_ >= 0) ::close(fd_);
    ::unlink(tmp_.c_str());
}

void AtomicFile::write(const void* data, size_t bytes) {
    NEMO_CHECK(fd_ >= 0 && !committed_, "cannot write ", path_, ": file already committed");
    const char* p = static_cast<const char*>(data);
    while (bytes > 0) {
        const ssize_t n = ::write(fd_, p, bytes);
        if (n < 0 && errno == EINTR) continue;
        NEMO_CHECK(n > 0, "cannot write ", path_, ": writing ", tmp_, " failed (",
                   n < 0 ? std::strerror(errno) : "no progress", ")");
        p += n;
        bytes -= size_t(n);
    }
}

void AtomicFile::commit() {
    NEMO_CHECK(fd_ >= 0 && !committed_, "cannot write ", path_, ": file already committed");
    NEMO_CHECK(::fsync(fd_) == 0, "cannot write ", path_, ": fsync failed (",
               std::strerror(errno), ")");
    if (evict_) ::posix_fadvise(fd_, 0, 0, POSIX_FADV_DONTNEED);
    const int rc = ::close(fd_);
    fd_ = -1;
    NEMO_CHECK(rc == 0, "cannot write ", path_, ": close failed (", std::strerror(errno), ")");
    NEMO_CHECK(::rename(tmp_.c_str(), path_.c_str()) == 0, "cannot write ", path_,
               ": rename from ", tmp_, " failed (", std::strerror(errno), ")");
    committed_ = true;
    // Make the rename itself durable; a failure here leaves a complete file, so ignore it.
    const size_t slash = path_.rfind('/');
    const std::string dir = slash == std::string::npos ? "." : path_.substr(0, slash + 1);
    const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {
        ::fsync(dfd);
        ::close(dfd);
    }
}

}  // namespace nemo
