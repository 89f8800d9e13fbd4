// safetensors reader/writer and the weights loader: round trips per dtype (checked
// against naive double-precision conversions written here), a table of malformed files
// that must each give a clear nemo::Error, and the atomic writer's failure behaviour.
#include <sys/resource.h>
#include <unistd.h>

#include <bit>
#include <catch2/catch.hpp>
#include <cmath>
#include <csignal>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>

#include "core/error.hpp"
#include "weights/config.hpp"
#include "weights/loader.hpp"
#include "weights/safetensors.hpp"
#include "tests/unit/test_util.hpp"

namespace fs = std::filesystem;
using nemo::Tensor;
using namespace nemo::weights;

using test_util::error_of;

namespace {

// A fresh directory per test case, removed afterwards.
struct TempDir {
    fs::path dir;
    TempDir() {
        static int counter = 0;
        dir = fs::path(NEMO_BUILD_DIR) / ("tmp-test_safetensors-" + std::to_string(::getpid()) +
                                          "-" + std::to_string(counter++));
        fs::remove_all(dir);
        fs::create_directories(dir);
    }
    ~TempDir() {
        std::error_code ec;
        fs::permissions(dir, fs::perms::owner_all, fs::perm_options::add, ec);
        fs::remove_all(dir, ec);
    }
    std::string operator/(const std::string& name) const { return (dir / name).string(); }
    std::vector<std::string> files() const {
        std::vector<std::string> out;
        for (const auto& e : fs::directory_iterator(dir)) out.push_back(e.path().filename());
        std::sort(out.begin(), out.end());
        return out;
    }
};

std::vector<uint8_t> read_bytes(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void write_bytes(const std::string& path, const std::vector<uint8_t>& bytes) {
    std::ofstream out(path, std::ios::binary);
    out.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}

// A file from its parts: 8-byte length (the header's size unless `len` overrides it),
// header text, data bytes.
std::vector<uint8_t> raw_file(const std::string& header, const std::vector<uint8_t>& data,
                              std::optional<uint64_t> len = std::nullopt) {
    const uint64_t n = len.value_or(header.size());
    std::vector<uint8_t> out(8 + header.size() + data.size());
    std::memcpy(out.data(), &n, 8);
    std::copy(header.begin(), header.end(), out.begin() + 8);
    std::copy(data.begin(), data.end(), out.begin() + 8 + std::ptrdiff_t(header.size()));
    return out;
}

// --- naive references, in double --------------------------------------------------------

double half_value(uint16_t h) {
    const int e = (h >> 10) & 31, m = h & 1023;
    const double s = (h & 0x8000) ? -1.0 : 1.0;
    if (e == 0) return s * std::ldexp(double(m), -24);
    if (e == 31) return m ? std::nan("") : s * INFINITY;
    return s * std::ldexp(1.0 + m / 1024.0, e - 15);
}

double bf16_value(uint16_t b) {
    const int e = (b >> 7) & 255, m = b & 127;
    const double s = (b & 0x8000) ? -1.0 : 1.0;
    if (e == 0) return s * std::ldexp(double(m), -133);
    if (e == 255) return m ? std::nan("") : s * INFINITY;
    return s * std::ldexp(1.0 + m / 128.0, e - 127);
}

// Round to nearest, ties to even, by searching the positive finite codes (which are
// ordered like their values) for the two neighbours of |x|. `overflow` is the smallest
// magnitude that rounds to infinity.
uint16_t round_naive(double x, uint16_t max_finite, uint16_t inf, double overflow,
                     double (*value)(uint16_t)) {
    const uint16_t sign = std::signbit(x) ? 0x8000 : 0;
    const double a = std::fabs(x);
    if (a >= overflow) return sign | inf;
    uint16_t lo = 0, hi = max_finite;  // largest code with value <= a
    while (lo < hi) {
        const uint16_t mid = uint16_t((lo + hi + 1) / 2);
        if (value(mid) <= a) lo = mid;
        else hi = uint16_t(mid - 1);
    }
    if (lo == max_finite || value(lo) == a) return sign | lo;
    const double dl = a - value(lo), du = value(uint16_t(lo + 1)) - a;
    if (dl < du || (dl == du && (lo & 1) == 0)) return sign | lo;
    return sign | uint16_t(lo + 1);
}

uint16_t f16_naive(float x) {
    return round_naive(x, 0x7bff, 0x7c00, 65520.0, half_value);
}
uint16_t bf16_naive(float x) {
    return round_naive(x, 0x7f7f, 0x7f80, bf16_value(0x7f7f) + std::ldexp(1.0, 119), bf16_value);
}

std::vector<uint16_t> raw_u16(const SafeTensorsFile& f, const std::string& name) {
    const TensorInfo& t = f.info(name);
    std::vector<uint16_t> out((t.end - t.begin) / 2);
    std::memcpy(out.data(), f.data_area().data() + t.begin, out.size() * 2);
    return out;
}

}  // namespace

TEST_CASE("safetensors: round trip of every dtype, shapes and metadata", "[weights]") {
    TempDir tmp;
    std::mt19937 rng(7);
    std::uniform_real_distribution<float> uni(-3.0f, 3.0f);
    std::uniform_int_distribution<int> bits8(128, 255), bits11(1024, 2047), sgn(0, 1),
        exp_bf(-130, 120), exp_h(-14, 15), sub(1, 1023);

    Tensor a = Tensor::empty({2, 3, 5});  // F32: any float
    for (float& v : a.values()) v = uni(rng);
    a.data()[0] = -0.0f;
    a.data()[1] = INFINITY;
    a.data()[2] = 1e-40f;  // a float32 subnormal
    // BF16: 8 significant bits survive exactly, over most of the exponent range
    // (incl. bf16 subnormals at 2^-133..).
    Tensor b = Tensor::empty({3, 1, 7});
    for (float& v : b.values())
        v = float((sgn(rng) ? -1 : 1) * std::ldexp(double(bits8(rng)), exp_bf(rng) - 7));
    // F16: 11 significant bits in the normal range, plus subnormals k * 2^-24.
    Tensor c = Tensor::empty({2, 9});
    for (int i = 0; i < 18; ++i)
        c.data()[i] = float((sgn(rng) ? -1 : 1) *
                            (i % 3 == 0 ? std::ldexp(double(sub(rng)), -24)
                                        : std::ldexp(double(bits11(rng)), exp_h(rng) - 10)));
    c.data()[1] = 65504.0f;
    c.data()[2] = -INFINITY;
    Tensor scalar = Tensor::from(std::vector<int64_t>{}, std::vector<float>{42.5f});
    Tensor empty({0, 3});
    Tensor five = Tensor::empty({1, 2, 1, 2, 3});
    for (int i = 0; i < 12; ++i) five.data()[i] = float(i);

    SafeTensorsWriter w;
    w.add("z.first", a);  // insertion order, not name order, decides the layout
    w.add("b", b, DType::BF16);
    w.add("c", c, DType::F16);
    w.add("scalar", scalar);
    w.add("empty", empty, DType::F16);
    w.add("five", five);
    w.set_metadata("format", "nemo-object");
    w.set_metadata("note", "gr\xc3\xbc\xc3\x9f \"quoted\"");
    const std::string path = tmp / "t.safetensors";
    w.write(path);
    REQUIRE(tmp.files() == std::vector<std::string>{"t.safetensors"});  // no temp left

    const std::vector<uint8_t> bytes = read_bytes(path);
    uint64_t hlen;
    std::memcpy(&hlen, bytes.data(), 8);
    REQUIRE(hlen % 8 == 0);
    REQUIRE(bytes[8 + hlen - 1] != '\0');

    const SafeTensorsFile f = SafeTensorsFile::open(path);
    REQUIRE(f.names() == std::vector<std::string>{"z.first", "b", "c", "scalar", "empty", "five"});
    REQUIRE(f.info("b").dtype == DType::BF16);
    REQUIRE(f.info("c").dtype == DType::F16);
    REQUIRE(f.info("five").shape == std::vector<int64_t>{1, 2, 1, 2, 3});
    REQUIRE(f.data_area().size() == 30 * 4 + 21 * 2 + 18 * 2 + 4 + 0 + 12 * 4);
    const std::pair<const char*, Tensor*> all[] = {{"z.first", &a}, {"b", &b},     {"c", &c},
                                                   {"scalar", &scalar}, {"empty", &empty},
                                                   {"five", &five}};
    for (const auto& [name, t] : all) {
        Tensor r = f.load(name);
        INFO(name);
        REQUIRE(r.shape() == t->shape());
        for (int64_t i = 0; i < r.numel(); ++i)
            REQUIRE(std::bit_cast<uint32_t>(r.data()[i]) == std::bit_cast<uint32_t>(t->data()[i]));
    }
    REQUIRE(f.load("z.first", {2, -1, 5}).numel() == 30);
    REQUIRE(f.metadata("format") == "nemo-object");
    REQUIRE(f.metadata("note") == "gr\xc3\xbc\xc3\x9f \"quoted\"");
    REQUIRE(!f.metadata("absent"));
    REQUIRE(f.metadata().size() == 2);
    REQUIRE(f.contains("b"));
    REQUIRE(!f.contains("nope"));

    const std::string e1 = error_of([&] { f.load("z.first", {2, 3, 4}); });
    REQUIRE_THAT(e1, Catch::Contains(path) && Catch::Contains("z.first") &&
                         Catch::Contains("[2, 3, 5]") && Catch::Contains("[2, 3, 4]"));
    REQUIRE_THAT(error_of([&] { f.info("nope"); }),
                 Catch::Contains(path) && Catch::Contains("nope"));

    // An in-memory copy reads the same.
    const SafeTensorsFile m = SafeTensorsFile::from_bytes(bytes, "mem");
    REQUIRE(m.names() == f.names());
    REQUIRE(m.fingerprint() == f.fingerprint());
}

TEST_CASE("safetensors: fingerprint is stable and content-sensitive", "[weights]") {
    TempDir tmp;
    Tensor t = Tensor::empty({100, 7});  // not a multiple of 32 bytes: exercises the tail
    for (int i = 0; i < 700; ++i) t.data()[i] = float(i) * 0.25f;
    auto write = [&](const std::string& name, const std::string& note) {
        SafeTensorsWriter w;
        w.add("w", t);
        w.set_metadata("note", note);
        w.write(tmp / name);
        return SafeTensorsFile::open(tmp / name).fingerprint();
    };
    const std::string fp = write("a", "x");
    REQUIRE(fp.size() == 16);
    REQUIRE(fp.find_first_not_of("0123456789abcdef") == std::string::npos);
    REQUIRE(write("b", "x") == fp);  // same bytes, another file
    REQUIRE(write("c", "y") != fp);  // metadata is part of the header
    t.data()[699] = 1.0f;            // last element: lives in the tail
    REQUIRE(write("d", "x") != fp);
    t.data()[699] = 699 * 0.25f;
    t.data()[3] = 1.0f;  // in the 32-byte lanes
    REQUIRE(write("e", "x") != fp);
}

TEST_CASE("safetensors: F16 widening is exact for all 65536 codes", "[weights]") {
    TempDir tmp;
    std::vector<uint8_t> data(65536 * 2);
    for (uint32_t h = 0; h < 65536; ++h) std::memcpy(&data[2 * h], &h, 2);
    const std::string hdr = R"({"h":{"dtype":"F16","shape":[65536],"data_offsets":[0,131072]},)"
                            R"("b":{"dtype":"BF16","shape":[256,256],"data_offsets":[131072,262144]}})";
    std::vector<uint8_t> both = data;
    both.insert(both.end(), data.begin(), data.end());
    write_bytes(tmp / "all", raw_file(hdr, both));
    const SafeTensorsFile f = SafeTensorsFile::open(tmp / "all");
    const Tensor h = f.load("h"), b = f.load("b");
    for (uint32_t i = 0; i < 65536; ++i) {
        INFO("code 0x" << std::hex << i);
        const double want_h = half_value(uint16_t(i)), want_b = bf16_value(uint16_t(i));
        if (std::isnan(want_h)) {
            REQUIRE(std::isnan(h.data()[i]));
            REQUIRE(std::signbit(h.data()[i]) == bool(i & 0x8000));
        } else {
            REQUIRE(double(h.data()[i]) == want_h);
            REQUIRE(std::signbit(h.data()[i]) == bool(i & 0x8000));  // -0 stays -0
        }
        // BF16 is the upper half of a float32, bit for bit (NaNs included).
        REQUIRE(std::bit_cast<uint32_t>(b.data()[i]) == i << 16);
        if (!std::isnan(want_b)) REQUIRE(double(b.data()[i]) == want_b);
    }
}

TEST_CASE("safetensors: F16/BF16 narrowing rounds to nearest even", "[weights]") {
    TempDir tmp;
    std::mt19937 rng(11);
    std::uniform_int_distribution<uint32_t> any;
    std::uniform_int_distribution<int> h16(0, 0x7bfe), b16(0, 0x7f7e);
    std::vector<float> xs = {0.0f, -0.0f, 1.0f, 65504.0f, 65519.99f, 65520.0f, -65520.0f,
                             1e10f, 5.96e-8f, 2.98e-8f, 2.99e-8f, 1e-30f, 3.4028235e38f,
                             INFINITY, -INFINITY};
    for (int i = 0; i < 20000; ++i) {
        float x = std::bit_cast<float>(any(rng));
        if (!std::isnan(x)) xs.push_back(x);
        // Exact midpoints between neighbouring codes (representable in float32) and
        // values either side, where ties-to-even and off-by-one mistakes show.
        const uint16_t h = uint16_t(h16(rng));
        const float mid_h = float((half_value(h) + half_value(uint16_t(h + 1))) / 2);
        const uint16_t b = uint16_t(b16(rng));
        const float mid_b = float((bf16_value(b) + bf16_value(uint16_t(b + 1))) / 2);
        for (float m : {mid_h, mid_b})
            for (float v : {m, std::nextafter(m, 0.0f), std::nextafter(m, INFINITY)})
                xs.push_back(i % 2 ? v : -v);
        xs.push_back(std::ldexp(float(i % 300), -30));  // half subnormals and below
    }
    Tensor t = Tensor::from({int64_t(xs.size())}, xs);
    Tensor nan = Tensor::from({3}, std::vector<float>{NAN, -NAN, std::bit_cast<float>(0x7f800001u)});
    SafeTensorsWriter w;
    w.add("h", t, DType::F16);
    w.add("b", t, DType::BF16);
    w.add("hn", nan, DType::F16);
    w.add("bn", nan, DType::BF16);
    w.write(tmp / "n");
    const SafeTensorsFile f = SafeTensorsFile::open(tmp / "n");
    const std::vector<uint16_t> h = raw_u16(f, "h"), b = raw_u16(f, "b");
    for (size_t i = 0; i < xs.size(); ++i) {
        INFO("x = " << xs[i] << " (0x" << std::hex << std::bit_cast<uint32_t>(xs[i]) << ")");
        REQUIRE(h[i] == f16_naive(xs[i]));
        REQUIRE(b[i] == bf16_naive(xs[i]));
    }
    for (const char* name : {"hn", "bn"}) {
        const Tensor r = f.load(name);
        for (int i = 0; i < 3; ++i) {
            REQUIRE(std::isnan(r.data()[i]));
            REQUIRE(std::signbit(r.data()[i]) == std::signbit(nan.data()[i]));
        }
    }
}

TEST_CASE("safetensors: unaligned data area and empty file", "[weights]") {
    TempDir tmp;
    const float v[3] = {1.5f, -2.25f, 3.0f};
    std::vector<uint8_t> data(12);
    std::memcpy(data.data(), v, 12);
    // Header of odd length: the data area starts at an odd address.
    write_bytes(tmp / "u", raw_file(R"({"x":{"dtype":"F32","shape":[3],"data_offsets":[0,12]}}   )", data));
    const Tensor x = SafeTensorsFile::open(tmp / "u").load("x");
    REQUIRE(x.data()[0] == 1.5f);
    REQUIRE(x.data()[1] == -2.25f);
    REQUIRE(x.data()[2] == 3.0f);

    SafeTensorsWriter().write(tmp / "e");
    const SafeTensorsFile e = SafeTensorsFile::open(tmp / "e");
    REQUIRE(e.names().empty());
    REQUIRE(e.data_area().empty());
}

TEST_CASE("safetensors: raw entries, aligned data area, bytes views", "[weights]") {
    TempDir tmp;
    // Bytes already in their dtype (bf16 codes of 1, -2, 0.5), written as they are.
    const uint16_t codes[3] = {0x3f80, 0xc000, 0x3f00};
    auto raw = std::make_shared<std::vector<uint8_t>>(6);
    std::memcpy(raw->data(), codes, 6);
    const Tensor f = Tensor::from({2}, std::vector<float>{4.0f, 5.0f});
    for (const size_t align : {size_t(8), size_t(64), size_t(4096)}) {
        SafeTensorsWriter w;
        w.align_data(align);
        w.add_bytes("h", DType::BF16, {3}, std::shared_ptr<const uint8_t>(raw, raw->data()));
        w.add("f", f);
        w.set_metadata("note", "x");
        const std::string path = tmp / ("a" + std::to_string(align));
        w.write(path);
        const SafeTensorsFile r = SafeTensorsFile::open(path);
        INFO("alignment " << align);
        CHECK(reinterpret_cast<uintptr_t>(r.data_area().data()) % align == 0);
        CHECK(raw_u16(r, "h") == std::vector<uint16_t>(codes, codes + 3));
        const Tensor h = r.load("h");
        CHECK(h.data()[0] == 1.0f);
        CHECK(h.data()[1] == -2.0f);
        CHECK(h.data()[2] == 0.5f);
        CHECK(std::memcmp(r.bytes("h").get(), codes, 6) == 0);
        CHECK(r.load("f").data()[1] == 5.0f);
        std::vector<uint8_t> copy(6);  // read through the file, not the mapping
        r.read_into({r.bytes("h").get(), 6}, copy.data());
        CHECK(std::memcmp(copy.data(), codes, 6) == 0);
        REQUIRE_THROWS_WITH(r.read_into({r.data_area().data() + r.data_area().size() - 2, 4}, copy.data()),
                            Catch::Contains("outside its data area"));
    }
    SafeTensorsWriter w;
    REQUIRE_THROWS_WITH(w.align_data(12), Catch::Contains("not a multiple of 8"));
    REQUIRE_THROWS_WITH(w.add_bytes("n", DType::F32, {-1}, nullptr), Catch::Contains("negative"));
    REQUIRE_THROWS_WITH(w.add_bytes("m", DType::F32, {2}, nullptr), Catch::Contains("has no data"));
}

TEST_CASE("safetensors: malformed files give a clear error naming file and tensor", "[weights]") {
    TempDir tmp;
    const std::vector<uint8_t> d24(24, 0);
    auto h = [](const std::string& entries) { return "{" + entries + "}"; };
    const std::string A16 = R"("a":{"dtype":"F32","shape":[4],"data_offsets":[0,16]})";
    const std::string B8 = R"("b":{"dtype":"F32","shape":[2],"data_offsets":[16,24]})";
    const std::vector<uint8_t> good = raw_file(h(A16 + "," + B8), d24);
    std::vector<uint8_t> truncated(good.begin(), good.end() - 5);
    std::string bad_utf8 = h(R"("a)" + std::string("\xff\xfe") +
                             R"(":{"dtype":"F32","shape":[4],"data_offsets":[0,16]})");

    struct Case {
        const char* what;
        std::vector<uint8_t> bytes;
        std::vector<std::string> must_name;
    };
    const std::vector<Case> cases = {
        {"empty file", {}, {"too small"}},
        {"shorter than the length field", {1, 0, 0}, {"too small"}},
        {"truncated data", truncated, {"b", "past the end"}},
        {"header longer than file", raw_file(h(A16), d24, 1000), {"1000", "past the end"}},
        {"header length 2^63", raw_file(h(A16), d24, uint64_t(1) << 63), {"exceeds"}},
        {"header length 2^64-1", raw_file(h(A16), d24, ~uint64_t(0)), {"exceeds"}},
        {"header length 1", raw_file("{", {}, 1), {"too small"}},
        {"overlap",
         raw_file(h(A16 + R"(,"b":{"dtype":"F32","shape":[4],"data_offsets":[8,24]})"), d24),
         {"a", "b", "overlaps"}},
        {"gap",
         raw_file(h(R"("a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)" + B8), d24),
         {"b", "[8, 16)", "no tensor"}},
        {"trailing bytes", raw_file(h(A16), d24), {"[16, 24)", "no tensor"}},
        {"range past end",
         raw_file(h(A16 + R"(,"b":{"dtype":"F32","shape":[4],"data_offsets":[16,32]})"), d24),
         {"b", "past the end"}},
        {"unknown dtype F64",
         raw_file(h(R"("w.x":{"dtype":"F64","shape":[3],"data_offsets":[0,24]})"), d24),
         {"w.x", "F64", "unsupported dtype"}},
        {"dtype not a string",
         raw_file(h(R"("a":{"dtype":4,"shape":[4],"data_offsets":[0,16]})"), d24), {"a", "dtype"}},
        {"shape/size mismatch",
         raw_file(h(R"("a":{"dtype":"F32","shape":[2,3],"data_offsets":[0,16]})"), d24),
         {"a", "[2, 3]", "16 bytes", "24"}},
        {"shape overflow",
         raw_file(h(R"("a":{"dtype":"F32","shape":[4611686018427387904,8],"data_offsets":[0,16]})"),
                  d24),
         {"a", "overflows"}},
        {"negative shape",
         raw_file(h(R"("a":{"dtype":"F32","shape":[-4],"data_offsets":[0,16]})"), d24),
         {"a", "[-4]", "non-negative"}},
        {"fractional shape",
         raw_file(h(R"("a":{"dtype":"F32","shape":[4.0],"data_offsets":[0,16]})"), d24),
         {"a", "non-negative integer"}},
        {"shape not a list",
         raw_file(h(R"("a":{"dtype":"F32","shape":4,"data_offsets":[0,16]})"), d24),
         {"a", "not a list"}},
        {"offsets reversed",
         raw_file(h(R"("a":{"dtype":"F32","shape":[0],"data_offsets":[16,0]})"), d24),
         {"a", "end before"}},
        {"offsets not a pair",
         raw_file(h(R"("a":{"dtype":"F32","shape":[4],"data_offsets":[0]})"), d24),
         {"a", "data_offsets"}},
        {"offsets negative",
         raw_file(h(R"("a":{"dtype":"F32","shape":[4],"data_offsets":[-16,0]})"), d24),
         {"a", "data_offsets"}},
        {"missing data_offsets", raw_file(h(R"("a":{"dtype":"F32","shape":[4]})"), d24),
         {"a", "data_offsets"}},
        {"entry not an object", raw_file(h(R"("a":[1,2])"), d24), {"a", "not an object"}},
        {"non-UTF-8 name", raw_file(bad_utf8, d24), {"not valid JSON", "\\xff"}},
        {"non-UTF-8 header", raw_file(std::string("\xc3\x28\x80\xe2\x82", 5), {}),
         {"not valid JSON", "\\xc3"}},
        {"control characters in a name",
         raw_file(h(R"("\u001b[31mred":{"dtype":"F32","shape":[4]})"), d24),
         {"tensor \\x1b[31mred", "data_offsets"}},
        {"invalid JSON", raw_file(R"({"a":{"dtype":"F32",)", d24), {"not valid JSON"}},
        {"binary garbage header", raw_file(std::string("\x01\x02\x03\x04", 4), {}), {"not valid JSON"}},
        {"JSON not an object", raw_file("[1, 2, 3]", {}), {"array", "not an object"}},
        {"JSON a string", raw_file(R"("text")", {}), {"not an object"}},
        {"metadata value not a string",
         raw_file(h(R"("__metadata__":{"format":"x","n":1},)" + A16 + "," + B8), d24),
         {"__metadata__", "\"n\"", "not a string"}},
        {"metadata not an object", raw_file(h(R"("__metadata__":["x"])"), {}), {"__metadata__"}},
        {"duplicate tensor name", raw_file(h(A16 + "," + A16), std::vector<uint8_t>(16)),
         {"duplicate tensor name a"}},
        {"duplicate field",
         raw_file(h(R"("a":{"dtype":"F32","dtype":"F16","shape":[4],"data_offsets":[0,16]})"),
                  std::vector<uint8_t>(16)),
         {"tensor a", "dtype", "repeats"}},
    };
    for (const Case& c : cases) {
        INFO("case: " << c.what);
        const std::string path = tmp / "bad.safetensors";
        write_bytes(path, c.bytes);
        std::string msg;
        try {
            SafeTensorsFile::open(path);
            FAIL("no error for a malformed file");
        } catch (const nemo::Error& e) {
            msg = e.what();
        }
        INFO("message: " << nemo::printable(msg));
        REQUIRE_THAT(msg, Catch::Contains(path));
        REQUIRE(nemo::printable(msg) == msg);  // no raw bytes of the damaged file
        for (const std::string& s : c.must_name) REQUIRE_THAT(msg, Catch::Contains(s));
        // The in-memory path applies the same checks.
        REQUIRE_THROWS_AS(SafeTensorsFile::from_bytes(c.bytes, "mem"), nemo::Error);
    }
    // The unmodified file is fine, so the cases above fail for the stated reason.
    write_bytes(tmp / "good", good);
    REQUIRE(SafeTensorsFile::open(tmp / "good").names() == std::vector<std::string>{"a", "b"});

    REQUIRE_THAT(error_of([&] { SafeTensorsFile::open(tmp / "missing"); }),
                 Catch::Contains("missing") && Catch::Contains("cannot open"));
    REQUIRE_THAT(error_of([&] { SafeTensorsFile::open(tmp.dir.string()); }),
                 Catch::Contains("not a regular file"));
    // More dims than a Tensor holds: readable header, clear error at load.
    write_bytes(tmp / "6d", raw_file(R"({"a":{"dtype":"F32","shape":[1,1,1,1,1,1],"data_offsets":[0,4]}})",
                                     std::vector<uint8_t>(4)));
    REQUIRE_THAT(error_of([&] { SafeTensorsFile::open(tmp / "6d").load("a"); }),
                 Catch::Contains("6d") && Catch::Contains("tensor a") && Catch::Contains("dims"));
}

TEST_CASE("safetensors writer: atomic, leaves nothing behind on failure", "[weights]") {
    TempDir tmp;
    Tensor t = Tensor::from({2}, std::vector<float>{1.0f, 2.0f});

    SafeTensorsWriter w;
    w.add("t", t);
    const std::string missing_dir = tmp / "no/such/dir/x.safetensors";
    REQUIRE_THAT(error_of([&] { w.write(missing_dir); }),
                 Catch::Contains(missing_dir) && Catch::Contains("No such file"));
    REQUIRE(tmp.files().empty());

    // Replacing a file: the old one stays intact until the new one is complete.
    const std::string path = tmp / "x.safetensors";
    write_bytes(path, {'o', 'l', 'd'});
    w.write(path);
    REQUIRE(SafeTensorsFile::open(path).load("t").data()[1] == 2.0f);
    REQUIRE(tmp.files() == std::vector<std::string>{"x.safetensors"});

    // A write that fails half way (file size limit): the target keeps its old content and
    // the temporary file is gone.
    {
        SafeTensorsWriter big;
        big.add("big", Tensor({1 << 16}));
        const std::vector<uint8_t> before = read_bytes(path);
        rlimit old{};
        REQUIRE(::getrlimit(RLIMIT_FSIZE, &old) == 0);
        const auto old_handler = std::signal(SIGXFSZ, SIG_IGN);
        rlimit small = old;
        small.rlim_cur = 4096;
        REQUIRE(::setrlimit(RLIMIT_FSIZE, &small) == 0);
        const std::string msg = error_of([&] { big.write(path); });
        ::setrlimit(RLIMIT_FSIZE, &old);
        std::signal(SIGXFSZ, old_handler);
        REQUIRE_THAT(msg, Catch::Contains(path));
        REQUIRE(read_bytes(path) == before);
        REQUIRE(tmp.files() == std::vector<std::string>{"x.safetensors"});
    }

    // A "directory" that is a regular file (works as root too, unlike permissions).
    write_bytes(tmp / "plain", {1});
    REQUIRE_THAT(error_of([&] { w.write(tmp / "plain/x"); }),
                 Catch::Contains("plain/x") && Catch::Contains("writable"));
    fs::remove(tmp.dir / "plain");

    if (::geteuid() != 0) {  // root writes anywhere
        fs::create_directories(tmp.dir / "ro");
        fs::permissions(tmp.dir / "ro", fs::perms::owner_read | fs::perms::owner_exec);
        REQUIRE_THAT(error_of([&] { w.write(tmp / "ro/x"); }),
                     Catch::Contains("ro/x") && Catch::Contains("writable"));
        fs::permissions(tmp.dir / "ro", fs::perms::owner_all);
        REQUIRE(fs::is_empty(tmp.dir / "ro"));
    }

    REQUIRE_THAT(error_of([&] { w.add("t", t); }), Catch::Contains("duplicate tensor name t"));
    REQUIRE_THROWS_AS(w.add("__metadata__", t), nemo::Error);
    REQUIRE_THROWS_AS(w.add("u", Tensor()), nemo::Error);
    SafeTensorsWriter bad;
    bad.add(std::string("bad\xff"), t);
    REQUIRE_THAT(error_of([&] { bad.write(tmp / "y"); }), Catch::Contains("UTF-8"));
    const std::vector<std::string> left = tmp.files();
    REQUIRE(std::count(left.begin(), left.end(), "x.safetensors") == 1);
    for (const std::string& name : left) REQUIRE((name == "ro" || name == "x.safetensors"));
}

TEST_CASE("loader: collects every problem and lists unused tensors", "[weights]") {
    TempDir tmp;
    SafeTensorsWriter w;
    w.add("blocks.0.w", Tensor::from({2, 3}, std::vector<float>{1, 2, 3, 4, 5, 6}));
    w.add("blocks.1.w", Tensor({4}));
    w.add("blocks.10.w", Tensor({1}));  // index 2 is absent: counting stops at 2
    w.add("head.b", Tensor({5}));
    w.add("mask_token", Tensor({1, 3}));
    w.add("stray", Tensor({7, 7}));
    w.write(tmp / "m");
    const SafeTensorsFile f = SafeTensorsFile::open(tmp / "m");

    Loader ok(f);
    REQUIRE(ok.count_indexed("blocks.") == 2);
    REQUIRE(ok.has_prefix("head."));
    REQUIRE(!ok.has_prefix("tail"));
    for (const char* n : {"blocks.0.w", "blocks.1.w", "blocks.10.w", "head.b"}) ok.take(n, f.info(n).shape);
    ok.ignore("mask_token");
    ok.ignore("stray");
    REQUIRE_NOTHROW(ok.finish());

    Loader l(f);
    const Tensor a = l.take("blocks.0.w", {2, -1});
    REQUIRE(a.data()[5] == 6.0f);
    const Tensor wrong = l.take("blocks.1.w", {5});  // wrong shape: zeros of the expected one
    REQUIRE(wrong.shape() == std::vector<int64_t>{5});
    const Tensor missing = l.take("head.w", {5, -1});
    REQUIRE(missing.shape() == std::vector<int64_t>{5, 1});
    REQUIRE(missing.data()[0] == 0.0f);
    REQUIRE(!l.take_optional("head.bias", {5}).defined());
    REQUIRE(l.take_optional("head.b", {5}).defined());
    l.take("blocks.10.w", {1, 1});  // rank mismatch
    l.ignore("mask_token");
    std::string msg;
    try {
        l.finish();
    } catch (const nemo::Error& e) {
        msg = e.what();
    }
    INFO(msg);
    REQUIRE_THAT(msg, Catch::Contains(tmp / "m") && Catch::Contains("4 problems"));
    REQUIRE_THAT(msg, Catch::Contains("tensor blocks.1.w has shape [4], expected [5]"));
    REQUIRE_THAT(msg, Catch::Contains("missing tensor head.w (expected shape [5, -1])"));
    REQUIRE_THAT(msg, Catch::Contains("tensor blocks.10.w has shape [1], expected [1, 1]"));
    REQUIRE_THAT(msg, Catch::Contains("unexpected tensor stray (shape [7, 7])"));
    REQUIRE_THAT(msg, !Catch::Contains("mask_token") && !Catch::Contains("head.bias") &&
                          !Catch::Contains("blocks.0.w"));
}

TEST_CASE("safetensors: reads a file written by the Python reference writer", "[weights]") {
    // tests/fuzz/make_seeds.py: x_i = (i - 5.5) / 3 (float32), i < 12, stored by
    // tests/reference/safetensors_io.py as F32, F16 and BF16 (torch's own rounding).
    const std::string path = std::string(NEMO_TESTS_DIR) + "/fuzz/corpus/safetensors/small.safetensors";
    const SafeTensorsFile f = SafeTensorsFile::open(path);
    REQUIRE(f.names() == std::vector<std::string>{"f32", "f16", "bf16", "scalar"});
    const Tensor a = f.load("f32", {3, 4}), h = f.load("f16", {2, 6}), b = f.load("bf16", {12});
    for (int i = 0; i < 12; ++i) {
        const float x = (float(i) - 5.5f) / 3.0f;
        REQUIRE(a.data()[i] == x);
        REQUIRE(double(h.data()[i]) == half_value(f16_naive(x)));
        REQUIRE(double(b.data()[i]) == bf16_value(bf16_naive(x)));
    }
    REQUIRE(f.load("scalar", std::span<const int64_t>{}).data()[0] == 2.5f);
    REQUIRE(f.metadata("format") == "nemo-model");
    const nemo::weights::ModelConfig c = nemo::weights::ModelConfig::from_json(*f.metadata("config"), path);
    REQUIRE(c.backbone_type == "vitb14");
    REQUIRE(c.dpt_conf_mode.vmax == INFINITY);
}
