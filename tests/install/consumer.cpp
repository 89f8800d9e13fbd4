// A user's C++ program on the installed <nemo/nemo.hpp> (tests/install/run.sh): the same
// job and arguments as consumer.c, through the RAII face.
//   consumer_cpp WEIGHTS OUT_DIR NUM_POINTS FX,FY,CX,CY X0,Y0,X1,Y1 ROW QUERIES TEMPLATE...
#include <nemo/nemo.hpp>

#include <cstdio>
#include <cstdlib>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

namespace {

struct Pixels {
    std::unique_ptr<float, void (*)(void*)> rgb{nullptr, nemo_free};
    nemo::api::Image image{};
};

void load(const std::string& list, std::vector<Pixels>& out) {
    std::stringstream ss(list);
    for (std::string p; std::getline(ss, p, ',');) {
        float* rgb = nullptr;
        int64_t h = 0, w = 0;
        nemo::api::check(nemo_image_load(p.c_str(), &rgb, &h, &w));
        Pixels& px = out.emplace_back();
        px.rgb.reset(rgb);
        px.image = {rgb, h, w};
    }
}

std::vector<nemo::api::Image> images_of(const std::vector<Pixels>& px) {
    std::vector<nemo::api::Image> v;
    for (const Pixels& p : px) v.push_back(p.image);
    return v;
}

}  // namespace

int main(int argc, char** argv) {
    using namespace nemo::api;
    if (argc < 9) return 2;
    try {
        Intrinsics K{};
        Box box{};
        if (std::sscanf(argv[4], "%lf,%lf,%lf,%lf", &K.fx, &K.fy, &K.cx, &K.cy) != 4 ||
            std::sscanf(argv[5], "%lf,%lf,%lf,%lf", &box.x0, &box.y0, &box.x1, &box.y1) != 4)
            return 2;
        std::vector<Pixels> queries, templates;
        load(argv[7], queries);
        for (int i = 8; i < argc; ++i) load(argv[i], templates);

        const Model model = Model::load(argv[1], LoadOptions(NEMO_PRECISION_DEFAULT, 2));
        const ModelInfo info = model.info();
        const Nemo obj = model.encode(images_of(templates), EncodeOptions::random(std::atoi(argv[3])));
        obj.save(std::string(argv[2]) + "/object.nemo");
        const Outputs out = model.decode(obj, images_of(queries));
        out.save(std::string(argv[2]) + "/outputs.safetensors");
        if (out.rows() != int64_t(queries.size()) || out.side() != info.image_size) return 1;

        // The same rows from a stream, each query against its one NeMO, timed.
        const Nemo* one[1] = {&obj};
        const Stream stream(model, one);
        const std::vector<int64_t> of(queries.size(), 0);
        DecodeTimings t;
        const Outputs again = stream.decode(images_of(queries), DecodeOptions().pair(of).time(t));
        const Array a = out.map(NEMO_MAP_CONF), b = again.map(NEMO_MAP_CONF);
        for (int64_t i = 0; i < numel(a); ++i)
            if (a.data[i] != b.data[i]) return 1;
        if (t.threads != 2 || !(t.head_ms > 0)) return 1;

        // A mistake is an exception here, the library's message in it.
        try {
            (void)out.pose(out.rows(), box, K, model.pose_params());
            return 1;
        } catch (const Error& e) {
            if (e.status() != NEMO_ERROR_ARGUMENT) return 1;
        }

        const Pose p = out.pose(std::atoi(argv[6]), box, K, model.pose_params());
        std::printf("{\"ok\": %s, \"valid_points\": %d, \"inlier_ratio\": %.17g, \"reason\": \"%s\", "
                    "\"T\": [", p.ok ? "true" : "false", p.valid_points, p.inlier_ratio, p.reason);
        for (int i = 0; i < 16; ++i) std::printf("%s%.17g", i ? ", " : "", p.T[i]);
        std::printf("]}\n");
        return 0;
    } catch (const Error& e) {
        std::fprintf(stderr, "consumer_cpp: %s\n", e.what());
        return 1;
    }
}
