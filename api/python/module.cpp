// nemo_cpp._core: the engine as a Python module, a client of the public C++ face
// (<nemo/nemo.hpp>, nemo::api), shaped as the official package's nemolib.model.Model (same
// method names, argument names, dict keys and shapes). numpy arrays in and out: float32
// C-contiguous inputs are read in place; outputs the library holds (decoded maps, NeMO
// arrays, depth images) are handed over without a copy (arrays.hpp). The GIL is released
// while the engine runs. The parts, by concern:
//   errors.cpp    the library's status as Python exceptions
//   log.cpp       the library's messages to logging.getLogger("nemo_cpp")
//   arrays.cpp    numpy conversion; values.cpp the argument parsers; nemos.cpp NeMO dicts
//   model.cpp     Model (load, encode, decode, NeMO edits, forward) and Stream
//   geometry.cpp  pose, detection, reconstruction, ICP with depth, alignment
//   files.cpp     NeMO, image, depth and sample-point files
#include "model.hpp"

PYBIND11_MODULE(_core, m) {
    m.doc() = "nemo.cpp: the NeMO engine as a Python module (see nemo_cpp's docstring)";
    nemo_py::bind_errors(m);
    nemo_py::bind_log(m);
    nemo_py::bind_model(m);
    nemo_py::bind_geometry(m);  // after bind_model: it adds methods to Model
    nemo_py::bind_files(m);
}
