#pragma once
// The exception mapping: the library's status picks the Python exception (ValueError for
// bad arguments and refusals, OSError where a file is read or written).
#include <nemo/nemo.hpp>
#include <pybind11/pybind11.h>

#include <stdexcept>

namespace nemo_py {

// A library failure while reading or writing a file (translated to OSError).
struct FileError : std::runtime_error {
    using std::runtime_error::runtime_error;
};

// f(), its NEMO_ERROR_FAILED (an unreadable or malformed file) thrown as a FileError.
template <class F>
auto file_op(F&& f) {
    try {
        return f();
    } catch (const nemo::api::Error& e) {
        if (e.status() == NEMO_ERROR_FAILED) throw FileError(e.what());
        throw;
    }
}


}  // namespace nemo_py
