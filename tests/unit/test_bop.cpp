// `nemo bop` on a tiny BOP-layout dataset written here (the demo scene and a template as
// test images, a cube as CAD model, NeMOs encoded from it with the bundled model): the
// BOP19 CSV must parse by the BOP toolkit's rules, every target instance must be either
// a pose or a failure, and the 2D detection JSON must carry the challenge's fields.
#include <catch2/catch.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>

#include "test_util.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

#ifdef NEMO_CLI
namespace {

const std::string kDemo = std::string(NEMO_TESTS_DIR) + "/../weights/default/demo";

void write(const fs::path& p, const std::string& text) {
    fs::create_directories(p.parent_path());
    std::ofstream(p) << text;
}

// The rules bop_toolkit_lib/inout.py load_bop_results (version "bop19") and
// check_bop_results apply, written down:
//  1. a first line holding "scene_id,im_id,obj_id,score,R,t,time" is the header, skipped;
//  2. every other line splits on "," into exactly 7 fields (an empty line fails);
//  3. scene_id, im_id, obj_id parse with Python int(), score and time with float();
//  4. R splits on whitespace into 9 floats (reshaped 3 x 3, row-major), t into 3 (mm);
//  5. all estimates of one (scene_id, im_id) have times within 0.001 s.
// Plus what makes the numbers usable: R is a rotation, everything finite.
struct BopRow {
    int scene, im, obj;
    double score, time;
    std::vector<double> R, t;
};

std::vector<BopRow> parse_bop19(const std::string& text) {
    std::vector<BopRow> rows;
    std::istringstream in(text);
    std::string line;
    int line_id = 0;
    const std::regex py_int(R"(\s*[+-]?\d+\s*)");
    const auto floats = [](const std::string& s) {
        std::istringstream f(s);
        std::vector<double> v;
        std::string w;
        while (f >> w) {
            size_t used = 0;
            v.push_back(std::stod(w, &used));
            REQUIRE(used == w.size());
        }
        return v;
    };
    const auto one_float = [&](const std::string& s) {
        const auto v = floats(s);
        REQUIRE(v.size() == 1);
        return v[0];
    };
    while (std::getline(in, line)) {
        ++line_id;
        if (line_id == 1 && line.find("scene_id,im_id,obj_id,score,R,t,time") != std::string::npos) continue;
        std::vector<std::string> e;
        std::stringstream ls(line);
        std::string field;
        while (std::getline(ls, field, ',')) e.push_back(field);
        if (!line.empty() && line.back() == ',') e.push_back("");
        INFO("line " << line_id << ": '" << line << "'");
        REQUIRE(e.size() == 7);
        for (int k = 0; k < 3; ++k) REQUIRE(std::regex_match(e[size_t(k)], py_int));
        BopRow r{std::stoi(e[0]), std::stoi(e[1]), std::stoi(e[2]), one_float(e[3]), one_float(e[6]),
                 floats(e[4]), floats(e[5])};
        REQUIRE(r.R.size() == 9);
        REQUIRE(r.t.size() == 3);
        rows.push_back(r);
    }
    std::map<std::pair<int, int>, double> times;
    for (const BopRow& r : rows) {
        auto [it, fresh] = times.emplace(std::make_pair(r.scene, r.im), r.time);
        if (!fresh) CHECK(std::abs(it->second - r.time) <= 0.001);
        CHECK(std::isfinite(r.score));
        CHECK(r.time >= 0);
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) {
                double d = 0;
                for (int k = 0; k < 3; ++k) d += r.R[size_t(i * 3 + k)] * r.R[size_t(j * 3 + k)];
                CHECK(d == Approx(i == j ? 1.0 : 0.0).margin(1e-5));
            }
        for (double v : r.t) CHECK(std::isfinite(v));
    }
    return rows;
}

std::string slurp(const fs::path& p) {
    std::ifstream in(p);
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

}  // namespace

TEST_CASE("bop: a tiny BOP dataset through nemo bop", "[cli][bop]") {
    const fs::path d = fs::path(NEMO_BUILD_DIR) / ("test_bop." + std::to_string(::getpid()));
    fs::remove_all(d);
    const fs::path ds = d / "ds", scene = ds / "test" / "000001";
    // models: a cube (half side 0.3, the demo object's units) for objects 1 and 2
    std::string ply = "ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\n"
                      "property float z\nelement face 6\nproperty list uchar int vertex_indices\nend_header\n";
    for (int i = 0; i < 8; ++i)
        ply += std::to_string(i & 1 ? 0.3 : -0.3) + " " + std::to_string(i & 2 ? 0.3 : -0.3) + " " +
               std::to_string(i & 4 ? 0.3 : -0.3) + "\n";
    ply += "4 0 2 3 1\n4 4 5 7 6\n4 0 1 5 4\n4 2 6 7 3\n4 0 4 6 2\n4 1 3 7 5\n";
    write(ds / "models" / "obj_000001.ply", ply);
    write(ds / "models" / "models_info.json",
          R"({"1": {"diameter": 1.04, "min_x": -0.3, "size_x": 0.6}, "2": {"diameter": 1.04}})");
    // images 0 (the demo scene, 160 x 160) and 1 (a template, 64 x 64), intrinsics of each
    const json sc = json::parse(slurp(kDemo + "/scene.json"));
    const json tp = json::parse(slurp(kDemo + "/templates.json"));
    const auto cam = [](const json& k, double depth_scale) {
        return json{{"cam_K", {k[0], 0, k[2], 0, k[1], k[3], 0, 0, 1}}, {"depth_scale", depth_scale}};
    };
    write(scene / "scene_camera.json", json{{"0", cam(sc["intrinsics"], 0.1)}, {"1", cam(tp[3]["intrinsics"], 0.1)}}.dump());
    fs::create_directories(scene / "rgb");
    fs::copy_file(kDemo + "/scene.png", scene / "rgb" / "000000.png");
    fs::copy_file(kDemo + "/templates/template_3.png", scene / "rgb" / "000001.png");
    fs::create_directories(scene / "depth");
    test_util::write_png16((scene / "depth" / "000000.png").string(), 160, 160, std::vector<uint16_t>(160 * 160, 36000));
    const json targets = json::array({{{"im_id", 0}, {"inst_count", 1}, {"obj_id", 1}, {"scene_id", 1}},
                                      {{"im_id", 0}, {"inst_count", 6}, {"obj_id", 2}, {"scene_id", 1}},
                                      {{"im_id", 1}, {"inst_count", 1}, {"obj_id", 1}, {"scene_id", 1}}});
    write(ds / "test_targets_bop19.json", targets.dump());

    // NeMOs from the demo templates, anchored with template 0's object-to-camera pose.
    std::string pose;
    for (int i = 0; i < 12; ++i)
        pose += (i ? "," : "") + tp[0]["T_object_to_camera"][i < 9 ? i / 3 : i - 9][i < 9 ? i % 3 : 3].dump();
    fs::create_directories(d / "nemos");
    std::string tpl;
    for (int i = 0; i < 3; ++i) tpl += " " + kDemo + "/templates/template_" + std::to_string(i) + ".png";
    auto r = test_util::run_nemo("encode --quiet --threads 2 --num-points 256 --mesh " +
                                     (ds / "models" / "obj_000001.ply").string() + " --anchor-pose " + pose +
                                     " --out " + (d / "nemos" / "obj_000001.nemo").string() + tpl,
                                 d.string());
    INFO(r.err);
    REQUIRE(r.status == 0);
    fs::copy_file(d / "nemos" / "obj_000001.nemo", d / "nemos" / "obj_000002.nemo");

    const std::string base = "bop --quiet --threads 2 --dataset " + ds.string() + " --split test --targets " +
                             (ds / "test_targets_bop19.json").string() + " --nemos " + (d / "nemos").string();
    // Lenient pose settings, so that the weak bundled model gives some poses to write.
    const std::string lenient = " --min-area 16 --keep-border --conf-threshold 0 --min-inlier-ratio 0 --min-points 6";
    const fs::path out = d / "res.csv";
    r = test_util::run_nemo(base + lenient + " --icp --out " + out.string() + " --detections " +
                                (d / "det.json").string(),
                            d.string());
    INFO(r.err);
    REQUIRE(r.status == 0);
    const std::string csv = slurp(out);
    REQUIRE(csv.rfind("scene_id,im_id,obj_id,score,R,t,time\n", 0) == 0);
    const std::vector<BopRow> rows = parse_bop19(csv);
    const json fails = json::parse(slurp(d / "res.failures.json"));
    REQUIRE(fails.is_array());
    CHECK(fails.size() >= 1);  // one object in the scene: not six instances of object 2
    WARN("nemo bop: " << rows.size() << " poses, " << fails.size() << " failures");
    // Every target instance is a pose or a failure, never dropped.
    std::map<std::tuple<int, int, int>, int> seen;
    for (const BopRow& row : rows) ++seen[{row.scene, row.im, row.obj}];
    for (const auto& f : fails) {
        REQUIRE(f["scene_id"].is_number_integer());
        REQUIRE(f["im_id"].is_number_integer());
        REQUIRE(f["obj_id"].is_number_integer());
        REQUIRE(f["reason"].is_string());
        CHECK_FALSE(f["reason"].get<std::string>().empty());
        ++seen[{f["scene_id"], f["im_id"], f["obj_id"]}];
    }
    for (const auto& t : targets) CHECK(seen[{t["scene_id"], t["im_id"], t["obj_id"]}] == t["inst_count"]);
    CHECK(seen.size() == targets.size());
    const json dets = json::parse(slurp(d / "det.json"));
    REQUIRE(dets.is_array());
    std::map<std::pair<int, int>, double> times;
    for (const auto& e : dets) {
        for (const char* k : {"scene_id", "image_id", "category_id"}) REQUIRE(e[k].is_number_integer());
        REQUIRE(e["score"].is_number());
        REQUIRE(e["bbox"].size() == 4);
        CHECK(e["bbox"][2].get<double>() > 0);
        CHECK(e["bbox"][3].get<double>() > 0);
        auto [it, fresh] = times.emplace(std::make_pair(int(e["scene_id"]), int(e["image_id"])), double(e["time"]));
        if (!fresh) CHECK(std::abs(it->second - double(e["time"])) <= 0.001);
    }

    // User errors: one line, non-zero exit, none of the three outputs.
    const auto fails_with = [&](const std::string& args, const std::string& what) {
        const fs::path o = d / "bad.csv";
        const auto res = test_util::run_nemo(args, d.string());
        INFO(args << " -> " << res.err);
        CHECK(res.status != 0);
        CHECK(std::count(res.err.begin(), res.err.end(), '\n') == 1);
        CHECK_THAT(res.err, Catch::Contains(what));
        CHECK_FALSE(fs::exists(o));
        CHECK_FALSE(fs::exists(d / "bad.failures.json"));
        CHECK_FALSE(fs::exists(d / "bad_det.json"));
    };
    const std::string bad = " --out " + (d / "bad.csv").string() + " --detections " + (d / "bad_det.json").string();
    fails_with(base + " --out " + (d / "bad.txt").string(), "must end in .csv");
    fs::remove(d / "nemos" / "obj_000002.nemo");
    fails_with(base + bad, "obj_000002.nemo does not exist");
    r = test_util::run_nemo("encode --quiet --num-points 64 --out " + (d / "nemos" / "obj_000002.nemo").string() + tpl,
                            d.string());
    REQUIRE(r.status == 0);
    fails_with(base + bad, "has no mesh_to_nemo");
    write(d / "targets_bad.json", R"([{"scene_id": 1, "im_id": 0}])");
    fails_with("bop --dataset " + ds.string() + " --split test --targets " + (d / "targets_bad.json").string() +
                   " --nemos " + (d / "nemos").string() + bad,
               "\"obj_id\"");
    write(d / "targets_3.json", R"([{"scene_id": 1, "im_id": 0, "obj_id": 3, "inst_count": 1}])");
    fails_with("bop --dataset " + ds.string() + " --split test --targets " + (d / "targets_3.json").string() +
                   " --nemos " + (d / "nemos").string() + bad,
               "does not list");
    // Fuzzer findings: inst_count 2^31 - 1 filled memory with failure entries; BOP JSON of
    // the wrong type gave nlohmann's message without the file.
    write(d / "targets_huge.json", R"([{"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 2147483647}])");
    fails_with("bop --dataset " + ds.string() + " --split test --targets " + (d / "targets_huge.json").string() +
                   " --nemos " + (d / "nemos").string() + bad,
               "targets_huge.json: entry 0 has inst_count 2147483647 (1 to 10000)");
    fs::copy_file(d / "nemos" / "obj_000001.nemo", d / "nemos" / "obj_000002.nemo", fs::copy_options::overwrite_existing);
    const json k = cam(sc["intrinsics"], 0.1)["cam_K"];
    write(scene / "scene_camera.json", json{{"0", {{"cam_K", json::array({"a", 0, 0, 0, 0, 0, 0, 0, 1})}}}}.dump());
    fails_with(base + bad, "000001/scene_camera.json: no cam_K (9 numbers) for image 0");
    write(scene / "scene_camera.json", json{{"0", {{"cam_K", k}, {"depth_scale", "0.1"}}}}.dump());
    fails_with(base + bad + " --icp", "000001/scene_camera.json: image 0 has depth_scale \"0.1\", not a number");
    fs::remove_all(d);
}
#endif
