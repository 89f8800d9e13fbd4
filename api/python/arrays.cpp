#include "arrays.hpp"

#include <algorithm>

namespace nemo_py {

std::string shape_of(const py::array& a) {
    std::string s = "(";
    for (py::ssize_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
    return s + (a.ndim() == 1 ? ",)" : ")");
}

FloatArray float_array(py::handle obj, const char* what, bool integers) {
    py::object o = py::reinterpret_borrow<py::object>(obj);
    if (!py::isinstance<py::array>(o)) {  // a torch tensor: detach().cpu(), torch not imported
        if (py::hasattr(o, "detach")) o = o.attr("detach")();
        if (py::hasattr(o, "cpu")) o = o.attr("cpu")();
        o = py::module_::import("numpy").attr("asarray")(o);
    }
    const py::array a = o;
    const char kind = a.dtype().kind();
    if (kind != 'f' && !(integers && (kind == 'i' || kind == 'u')))
        throw py::value_error(std::string(what) + ": dtype " + py::str(a.dtype()).cast<std::string>() +
                              " is not a floating-point type");
    return FloatArray::ensure(a);
}

std::vector<double> doubles(py::handle obj, const char* what, py::ssize_t n) {
    const py::array_t<double, py::array::c_style | py::array::forcecast> a =
        py::module_::import("numpy").attr("asarray")(obj, "float64");
    if (a.size() != n)
        throw py::value_error(std::string(what) + ": " + std::to_string(n) +
                              " numbers expected, got shape " + shape_of(a));
    return {a.data(), a.data() + n};
}

py::array_t<float> view(const api::Array& a, py::handle base, bool writeable, Shape prefix) {
    for (int i = 0; i < a.rank; ++i) prefix.push_back(a.shape[i]);
    return view(a.data, prefix, base, writeable);
}

py::array_t<double> matrix(const double* values, py::ssize_t rows, py::ssize_t cols) {
    py::array_t<double> a({rows, cols});
    std::copy(values, values + rows * cols, a.mutable_data());
    return a;
}

}  // namespace nemo_py
