#pragma once
// NeMOs as Python dicts (the official encode_images dict, with what our .nemo files record
// beside the arrays) and back.
#include "arrays.hpp"

namespace nemo_py {

// NeMOs (one per batch row) as the official dict, arrays [b, n, ...]: views of a single
// NeMO (the arrays keep it alive), copies when several are stacked.
py::dict nemo_dict(std::vector<api::Nemo>&& nemos);

// One NeMO's array `key` of a dict: [1, n, c] or [n, c].
FloatArray nemo_field(const py::dict& d, const char* key);

// One NeMO from a dict of nemo_dict()'s form (the library copies the arrays).
api::Nemo nemo_from_dict(const py::dict& d);
// NeMOs from a list of such dicts.
std::vector<api::Nemo> nemos_from_dicts(const std::vector<py::dict>& dicts);
// Pointers to them, as the library's calls take them.
std::vector<const api::Nemo*> pointers(const std::vector<api::Nemo>& nemos);

// A NeMO of features_3d_updated [n, d] alone (what the official decoder takes), encoded
// by the model of `identity` and `image_size`: the other arrays are zeros and the template
// count 1, which decoding does not read (nemo_object_create checks them all).
api::Nemo features_nemo(const float* features, int64_t n, int64_t d, const std::string& identity,
                        int64_t image_size);

}  // namespace nemo_py
