#include "cli/bop_io.hpp"

#include <algorithm>
#include <climits>

#include "core/error.hpp"

namespace nemo::cli {

nlohmann::json parse_json_text(const std::string& text, const std::string& what, const std::string& path) {
    try {
        return nlohmann::json::parse(text);
    } catch (const nlohmann::json::exception& e) {
        fail(what, " ", path, ": not valid JSON (", e.what(), ")");
    }
}

std::vector<BopTarget> parse_targets(const nlohmann::json& j, const std::string& path) {
    NEMO_CHECK(j.is_array() && !j.empty(), "targets file ", path, ": expected a non-empty JSON list");
    std::vector<BopTarget> out;
    for (size_t i = 0; i < j.size(); ++i) {
        const auto id = [&](const char* key, int fallback) {
            const auto& e = j[i];
            if (!e.contains(key) && fallback >= 0) return fallback;
            NEMO_CHECK(e.is_object() && e.contains(key) && e[key].is_number_integer() && e[key].get<int64_t>() >= 0 &&
                           e[key].get<int64_t>() <= INT32_MAX,
                       "targets file ", path, ": entry ", i, " needs a non-negative integer \"", key, "\"");
            return e[key].get<int>();
        };
        BopTarget t{id("scene_id", -1), id("im_id", -1), id("obj_id", -1), id("inst_count", 1)};
        // Each missing instance becomes a failure entry: a count no image holds would fill
        // memory with them (inst_count 2^31 did, then aborted).
        NEMO_CHECK(t.count >= 1 && t.count <= kMaxBopInstances, "targets file ", path, ": entry ", i,
                   " has inst_count ", t.count, " (1 to ", kMaxBopInstances, ")");
        out.push_back(t);
    }
    return out;
}

namespace {

// The entry of image `im`, an object holding cam_K as 9 numbers.
const nlohmann::json& camera_entry(const nlohmann::json& cams, int im, const std::string& scene_dir) {
    const std::string key = std::to_string(im);
    const auto numbers = [](const nlohmann::json& v) {
        return v.is_array() && v.size() == 9 && std::all_of(v.begin(), v.end(), [](const auto& x) { return x.is_number(); });
    };
    NEMO_CHECK(cams.is_object() && cams.contains(key) && cams[key].is_object() && cams[key].contains("cam_K") &&
                   numbers(cams[key]["cam_K"]),
               scene_dir, "/scene_camera.json: no cam_K (9 numbers) for image ", im);
    return cams[key];
}

}  // namespace

api::Intrinsics bop_intrinsics(const nlohmann::json& cams, int im, const std::string& scene_dir) {
    const std::vector<double> k9 = camera_entry(cams, im, scene_dir)["cam_K"].get<std::vector<double>>();
    const api::Intrinsics K{k9[0], k9[4], k9[2], k9[5]};
    NEMO_CHECK(K.fx > 0 && K.fy > 0, scene_dir, "/scene_camera.json: image ", im, " has focal lengths <= 0");
    return K;
}

double bop_depth_scale(const nlohmann::json& cams, int im, const std::string& scene_dir) {
    const nlohmann::json scale = camera_entry(cams, im, scene_dir).value("depth_scale", nlohmann::json(1.0));
    NEMO_CHECK(scale.is_number(), scene_dir, "/scene_camera.json: image ", im, " has depth_scale ",
               printable(scale.dump()), ", not a number");
    return scale.get<double>();
}

}  // namespace nemo::cli
