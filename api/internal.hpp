#pragma once
// What the C API's implementation files share (not installed): the handle structs, the
// guard that turns exceptions into a status and the per-thread message, and argument
// checks that fail with NEMO_ERROR_ARGUMENT.
#include <nemo/nemo.h>

#include <atomic>
#include <cstdint>
#include <cstring>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "core/error.hpp"
#include "core/tensor.hpp"
#include "nets/model.hpp"
#include "nets/stream.hpp"

// Every handle starts with a tag, so a handle of another kind (or a zeroed one) is refused.
enum : uint32_t {
    kModelTag = 0x6e6d6f64,    // "nmod"
    kObjectTag = 0x6e6f626a,   // "nobj"
    kOutputsTag = 0x6e6f7574,  // "nout"
    kStreamTag = 0x6e737472,   // "nstr"
    kDetectionTag = 0x6e646574,     // "ndet"
    kReconstructionTag = 0x6e726563, // "nrec"
    kFileTag = 0x6e66696c            // "nfil"
};

struct nemo_model {
    uint32_t tag = kModelTag;
    nemo::Model model;
    // nemo_model_set_threads' count, shared with the model's streams, which read it at
    // each decode (and keep it when the model is freed).
    std::shared_ptr<std::atomic<int>> threads = std::make_shared<std::atomic<int>>(0);
    std::string config_json;
};

struct nemo_object {
    uint32_t tag = kObjectTag;
    nemo::NemoObject obj;
};

// Decoded maps and what an outputs file records of the model that made them.
struct nemo_outputs {
    uint32_t tag = kOutputsTag;
    nemo::DecodedMaps maps;
    std::string model_identity, conf_mode;
    double conf_min = 0, conf_max = 0;
};

struct nemo_stream {
    uint32_t tag = kStreamTag;
    std::shared_ptr<std::atomic<int>> threads;  // its model's
    nemo::Stream stream;
};

namespace nemo::api_impl {

// A caller's mistake the library detected at its boundary: NEMO_ERROR_ARGUMENT.
struct ArgumentError : std::runtime_error {
    using std::runtime_error::runtime_error;
};

template <class... Args>
[[noreturn]] void bad_argument(const Args&... args) {
    std::ostringstream os;
    nemo::detail::append(os, args...);
    throw ArgumentError(os.str());
}

// Runs f; an exception becomes the status, its message this thread's nemo_last_error().
template <class F>
nemo_status guard(const char* function, F&& f) noexcept;
nemo_status fail_status(const char* function);  // inside a catch block
void clear_error();

template <class F>
nemo_status guard(const char* function, F&& f) noexcept {
    try {
        f();
        return NEMO_OK;
    } catch (...) {
        return fail_status(function);
    }
}

template <class T>
void need(const T* p, const char* what) {
    if (!p) bad_argument(what, " is NULL");
}
// The handle, checked for NULL and for its kind.
template <class H>
const H& handle(const H* h, uint32_t tag, const char* what) {
    need(h, what);
    if (h->tag != tag) bad_argument(what, " is not a ", what, " handle");
    return *h;
}
inline const nemo_model& model_of(const nemo_model* m) { return handle(m, kModelTag, "model"); }
inline const nemo_object& object_of(const nemo_object* o) { return handle(o, kObjectTag, "nemo"); }
inline const nemo_outputs& outputs_of(const nemo_outputs* o) {
    return handle(o, kOutputsTag, "outputs");
}
// struct_size of a growable struct: at least its first field, at most what we know.
void check_size(size_t struct_size, size_t known, const char* what);

// Growable structs (first field struct_size): their *_init zeroes them and sets the size;
// a caller's struct is read as its struct_size bytes over our defaults (`init`), and
// written back as that many bytes, its struct_size kept.
template <class T>
void init_struct(T* p) {
    if (!p) return;
    *p = {};
    p->struct_size = sizeof *p;
}
template <class T>
T read_struct(const T* in, void (*init)(T*), const char* what) {
    T out;
    init(&out);
    if (!in) return out;  // NULL: the defaults
    check_size(in->struct_size, sizeof out, what);
    std::memcpy(static_cast<void*>(&out), in, in->struct_size);
    return out;
}
template <class T>
void write_struct(const T& value, T* out, const char* what) {
    need(out, what);
    const size_t size = out->struct_size;
    check_size(size, sizeof value, what);
    std::memcpy(static_cast<void*>(out), &value, size);
    out->struct_size = size;
}

// An enum field of a caller's struct as its integer: a value outside the enum (a caller's
// mistake, checked after this) may not be loaded as the enum itself.
template <class E>
std::underlying_type_t<E> enum_value(const E& field) {
    std::underlying_type_t<E> v;
    static_assert(sizeof v == sizeof field);
    std::memcpy(&v, &field, sizeof v);
    return v;
}

// Frees a handle of its kind; NULL and handles of other kinds are left alone.
template <class H>
void free_handle(H* h, uint32_t tag) {
    if (h && h->tag == tag) {
        h->tag = 0;
        delete h;
    }
}
// Finite number, else bad_argument naming it.
double finite(double v, const char* what);

// Copies of caller images as [h, w, 3] tensors, checked (non-NULL data, sizes, finite).
std::vector<Tensor> images(const nemo_image* images, size_t count, const char* what);
// Copies of floats [shape], checked finite.
Tensor array(const float* data, std::initializer_list<int64_t> shape, const char* what);
nemo_array view(const Tensor& t, const char* what);
std::vector<NemoObject> nemos(const nemo_object* const* nemos, size_t count);

// A model's thread count on the calling thread for the scope of one call.
class ModelThreads {
public:
    explicit ModelThreads(int threads);
    explicit ModelThreads(const nemo_model& m) : ModelThreads(m.threads->load()) {}
    explicit ModelThreads(const nemo_stream& s) : ModelThreads(s.threads->load()) {}
    ~ModelThreads();
    ModelThreads(const ModelThreads&) = delete;
    ModelThreads& operator=(const ModelThreads&) = delete;

private:
    int saved_;
};

// A new outputs handle for maps the model decoded.
nemo_outputs* outputs_for(const Model& m, DecodedMaps maps);

}  // namespace nemo::api_impl
