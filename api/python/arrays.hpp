#pragma once
// numpy conversion, both ways. In: float32 C-contiguous arrays are read in place, other
// float arrays (and torch tensors, through their own __array__) converted. Out: arrays over
// the library's buffers, not copies; their base (a capsule, or the Python object that holds
// the handle) keeps the buffer alive for as long as any of them lives.
#include <nemo/nemo.hpp>
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace nemo_py {

namespace py = pybind11;
namespace api = nemo::api;

using FloatArray = py::array_t<float, py::array::c_style | py::array::forcecast>;
using Shape = std::vector<py::ssize_t>;

// "(2, 3)", "(4,)": a shape as numpy prints it, for messages.
std::string shape_of(const py::array& a);

// `obj` as float32 C-contiguous. Integer, bool and other dtypes are refused unless
// `integers`: 8-bit pixels or indices are not the [0, 1] floats and coordinates expected.
FloatArray float_array(py::handle obj, const char* what, bool integers = false);

// `obj` as exactly n float64 values (boxes, intrinsics, poses: not rounded to float32).
std::vector<double> doubles(py::handle obj, const char* what, py::ssize_t n);

// A capsule that owns `owned` (a handle of the C++ face), as the base of arrays over it.
template <class T>
py::capsule keeper(T&& owned) {
    using Owned = std::decay_t<T>;
    return py::capsule(new Owned(std::forward<T>(owned)),
                       [](void* p) { delete static_cast<Owned*>(p); });
}

// An array over `data` [shape] (C order) that `base` keeps alive; no copy. Read-only unless
// `writeable`, which callers pass where the buffer is this result's alone (a handle made
// for the call and held by nothing else), so writing to it is writing to one's own copy.
template <class T>
py::array_t<T> view(const T* data, const Shape& shape, py::handle base, bool writeable) {
    py::array_t<T> a(shape, const_cast<T*>(data), base);
    if (!writeable) a.attr("setflags")(py::arg("write") = false);
    return a;
}
// The same of a library array view, its shape after `prefix`.
py::array_t<float> view(const api::Array& a, py::handle base, bool writeable, Shape prefix = {});

// A new float64 array [rows, cols] holding a copy of `values`.
py::array_t<double> matrix(const double* values, py::ssize_t rows, py::ssize_t cols);

// {key: get(handle, which)} over handles' arrays (one handle per batch row), [rows, ...]:
// views when there is one handle (moved into the arrays' base), a stacked copy otherwise.
template <class Handle, class Which, size_t N, class Get>
py::dict stacked_dict(std::vector<Handle>&& handles, const std::pair<const char*, Which> (&keys)[N],
                      Get get) {
    py::dict d;
    if (handles.size() == 1) {
        const py::capsule base = keeper(std::move(handles.front()));
        const Handle& h = *static_cast<const Handle*>(base.get_pointer());
        for (const auto& [key, which] : keys) d[key] = view(get(h, which), base, true, {1});
        return d;
    }
    for (const auto& [key, which] : keys) {
        const api::Array first = get(handles.front(), which);
        Shape shape{py::ssize_t(handles.size())};
        for (int i = 0; i < first.rank; ++i) shape.push_back(first.shape[i]);
        py::array_t<float> out(shape);
        float* dst = out.mutable_data();
        for (const Handle& h : handles) {
            const api::Array a = get(h, which);
            std::copy(a.data, a.data + api::numel(a), dst);
            dst += api::numel(a);
        }
        d[key] = out;
    }
    return d;
}

}  // namespace nemo_py
