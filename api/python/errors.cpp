#include "errors.hpp"

namespace nemo_py {

namespace py = pybind11;

void bind_errors(py::module_& m) {
    py::register_exception<FileError>(m, "FileError", PyExc_OSError);
    py::register_exception_translator([](std::exception_ptr p) {
        try {
            if (p) std::rethrow_exception(p);
        } catch (const nemo::api::Error& e) {
            PyObject* type = PyExc_ValueError;  // NEMO_ERROR_ARGUMENT, NEMO_ERROR_FAILED
            if (e.status() == NEMO_ERROR_OUT_OF_MEMORY) type = PyExc_MemoryError;
            if (e.status() == NEMO_ERROR_UNSUPPORTED) type = PyExc_NotImplementedError;
            if (e.status() == NEMO_ERROR_INTERNAL) type = PyExc_RuntimeError;
            PyErr_SetString(type, e.what());
        }
    });
}

}  // namespace nemo_py
