#pragma once
// nemo bop's work in pieces: the plan (targets, NeMOs, model), one image's outputs, and the
// files written from every image's outputs. `nemo bop` runs the images in a loop; the
// Python module's Dask helper (nemo_cpp.distributed) runs the same pieces on workers, so
// its merged files are nemo bop's by construction.
#include <map>
#include <mutex>
#include <nemo/nemo.hpp>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "cli/args.hpp"
#include "cli/bop_io.hpp"
#include "cli/common.hpp"

namespace nemo::cli {

// One image's share of the outputs, in the order nemo bop writes them.
struct BopImageResult {
    std::string csv;  // its BOP19 lines, each ending in the image's time and '\n'
    nlohmann::json fails = nlohmann::json::array(), dets = nlohmann::json::array();
};

class BopJob {
public:
    // nemo bop's options.
    static std::vector<OptionSpec> specs();
    // Checks the options and outputs' folders, reads the targets and NeMOs, opens the model
    // (open_model: once per process).
    BopJob(const Args& a, const Reporter& r);

    // The images of the targets, in the order of their first target.
    size_t size() const { return images_.size(); }
    std::pair<int, int> image(size_t i) const { return images_.at(i).first; }
    // Detection, pose (and ICP) of every target of image i. Safe to call from several
    // threads at once.
    BopImageResult run(size_t i) const;
    // The CSV, failures and detections files from every image's result (in image order),
    // each written atomically; returns the summary line.
    std::string write(const std::vector<BopImageResult>& results) const;

private:
    const nlohmann::json& cameras(int scene, const std::string& scene_dir) const;

    Reporter r_;
    std::string root_, split_, out_, failures_path_, detections_;
    bool icp_ = false, force_ = false;
    api::DetectParams dp_;
    std::map<int, api::Nemo> nemos_;
    const api::Model* model_ = nullptr;
    api::PoseParams base_;
    std::vector<std::pair<std::pair<int, int>, std::vector<BopTarget>>> images_;
    mutable std::mutex cameras_mutex_;
    mutable std::map<int, nlohmann::json> cameras_;  // scene_camera.json of each scene seen
};

}  // namespace nemo::cli
