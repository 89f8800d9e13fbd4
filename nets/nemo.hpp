#pragma once
// nemo.cpp, the one header an application includes (installed as <nemo/nemo.hpp>).
//
//   nemo::Model model = nemo::Model::load("model.safetensors");
//   nemo::NemoObject obj = model.encode(templates, 1500, /*seed=*/0);   // [H,W,3] in [0,1]
//   obj.save("object.nemo");
//   nemo::DecodedMaps maps = model.decode(obj, queries);   // pts3d [Q,S,S,3], conf, masks
//
// Errors are nemo::Error with a message naming the file, tensor or shape at fault.
#include "core/error.hpp"
#include "core/image.hpp"
#include "core/tensor.hpp"
#include "core/threads.hpp"
#include "nets/model.hpp"
#include "nets/nemo_object.hpp"
#include "nets/preprocess.hpp"
#include "nets/stream.hpp"
#include "weights/config.hpp"
