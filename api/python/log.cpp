// The library's messages (nemo_log_set) to Python's logging, logger "nemo_cpp".
#include "model.hpp"

namespace nemo_py {

namespace py = pybind11;

namespace {

// Any thread may call this, one that does not hold the GIL included (a load releases it).
void to_logging(nemo_log_level level, const char* text, void*) noexcept {
    if (!Py_IsInitialized()) return;
    py::gil_scoped_acquire gil;
    try {
        const int python_level = level == NEMO_LOG_ERROR ? 40 : level == NEMO_LOG_WARNING ? 30 : 20;
        py::module_::import("logging").attr("getLogger")("nemo_cpp").attr("log")(python_level, text);
    } catch (py::error_already_set& e) {
        e.discard_as_unraisable("nemo_cpp's log hook");
    }
}

// The library calls the hook under its own lock, which the hook holds while it waits for
// the GIL: so the hook is set with the GIL released, as every call that may log is made.
void set_hook(nemo_log_callback hook) {
    py::gil_scoped_release release;
    nemo::api::set_log(hook);
}

}  // namespace

void bind_log(py::module_&) {
    set_hook(&to_logging);
    // The library outlives the interpreter: its messages go back to stderr at exit.
    py::module_::import("atexit").attr("register")(py::cpp_function([] { set_hook(nullptr); }));
}

}  // namespace nemo_py
