#pragma once
// What `nemo bop` reads from a BOP dataset, as plain values: the targets file and a
// scene's scene_camera.json entries. Text or parsed JSON in, every error a nemo::Error
// naming the file; no file system, so tests/fuzz/fuzz_bop.cpp runs these on any bytes.
#include <nemo/nemo.hpp>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace nemo::cli {

// JSON text of the file `path` (`what` says which file it is in messages).
nlohmann::json parse_json_text(const std::string& text, const std::string& what, const std::string& path);

// Instances of one object in one image, at most (BOP datasets have a few dozen).
constexpr int kMaxBopInstances = 10000;

// One target of the BOP targets file (BOP19: scene_id, im_id, obj_id, inst_count).
struct BopTarget {
    int scene = 0, image = 0, obj = 0, count = 1;
};
// The targets file's list: ids non-negative 32-bit integers, 1 <= count <= kMaxBopInstances.
std::vector<BopTarget> parse_targets(const nlohmann::json& j, const std::string& path);

// Image `im` of a scene's scene_camera.json (`cams`, read from scene_dir): the intrinsics
// of its cam_K (positive focal lengths), its depth_scale (mm per depth unit, default 1).
api::Intrinsics bop_intrinsics(const nlohmann::json& cams, int im, const std::string& scene_dir);
double bop_depth_scale(const nlohmann::json& cams, int im, const std::string& scene_dir);

}  // namespace nemo::cli
