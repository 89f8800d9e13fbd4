#pragma once
// The Python module's parts, each registered by one bind_* call of module.cpp, and the
// loaded model they share.
#include <nemo/nemo.hpp>
#include <pybind11/pybind11.h>

namespace nemo_py {

// A loaded model and what it says of itself (info.threads is the count at load;
// Model.threads reads the current one).
struct Model {
    nemo::api::Model model;
    nemo::api::ModelInfo info;
};

void bind_errors(pybind11::module_& m);    // errors.cpp: the exception mapping
void bind_log(pybind11::module_& m);       // log.cpp: the library's messages to `logging`
void bind_model(pybind11::module_& m);     // model.cpp: Model, encode, decode, Stream
void bind_geometry(pybind11::module_& m);  // geometry.cpp: pose, detection, ICP, alignment
void bind_files(pybind11::module_& m);     // files.cpp: NeMO, image, depth, points files

}  // namespace nemo_py
