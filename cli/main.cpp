// nemo: the command line of nemo.cpp. Every command prints one clear line on stderr and
// exits non-zero on error, and writes its outputs atomically (no partial files).
#include <cstdio>
#include <cstring>
#include <functional>
#include <string>
#include <vector>

#include "cli/commands.hpp"
#include "core/error.hpp"

namespace {

struct Command {
    const char* name;
    const char* summary;
    std::function<int(int, char**)> run;
    int error_status = 1;  // the exit status of an error (compare-precision's 1 is a verdict)
};

const std::vector<Command>& commands() {
    using namespace nemo::cli;
    static const std::vector<Command> list = {
        {"info", "what a weights, NeMO or decoder-output file holds", cmd_info},
        {"pack", "a pre-packed copy of a weights file, which loads by mapping it", cmd_pack},
        {"encode", "build a NeMO from template images", cmd_encode},
        {"decode", "dense predictions (masks, pointmap, confidence) for query images", cmd_decode},
        {"pose", "6DoF pose of the object in an image (or from saved decoder outputs)", cmd_pose},
        {"detect", "boxes, masks and scores of every instance in an image", cmd_detect},
        {"reconstruct", "fused coloured point cloud (PLY) and camera poses from views", cmd_reconstruct},
        {"merge", "concatenate NeMOs of the same object and anchor", cmd_merge},
        {"transform", "rotate, translate and scale a NeMO", cmd_transform},
        {"track", "masks and poses of NeMOs on every frame of a video, camera or image sequence", cmd_track},
        {"bop", "BOP19 results (CSV), 2D detections and failures for a BOP dataset's targets", cmd_bop},
        {"compare-precision", "what a precision (int8, bf16) changes in the maps, masks and poses of images",
         cmd_compare_precision, 2},
    };
    return list;
}

void usage(FILE* out) {
    std::fprintf(out,
                 "usage: nemo COMMAND [options]   (nemo COMMAND --help for each)\n"
                 "Installed, this command is nemo-cpp (Debian's file manager owns nemo).\n\n"
                 "NeMO (Neural Memory Objects) inference: templates -> NeMO -> masks, "
                 "pointmap, pose.\n\nCommands:\n");
    for (const Command& c : commands()) std::fprintf(out, "  %-18s %s\n", c.name, c.summary);
    std::fprintf(out, "\nWithout --weights, commands use the bundled default model (random "
                      "weights: it shows the pipeline, not perception).\n");
}

}  // namespace

int main(int argc, char** argv) {
    if (argc < 2) {
        usage(stderr);
        return 2;
    }
    const std::string name = argv[1];
    if (name == "--help" || name == "-h" || name == "help") {
        usage(stdout);
        return 0;
    }
    for (const Command& c : commands()) {
        if (name != c.name) continue;
        try {
            return c.run(argc, argv);
        } catch (const nemo::Error& e) {
            std::fprintf(stderr, "nemo %s: error: %s\n", c.name, e.what());
        } catch (const std::bad_alloc&) {
            std::fprintf(stderr, "nemo %s: error: out of memory\n", c.name);
        } catch (const std::exception& e) {
            std::fprintf(stderr, "nemo %s: error: %s\n", c.name, e.what());
        }
        return c.error_status;
    }
    std::fprintf(stderr, "nemo: unknown command '%s' (see nemo --help)\n", name.c_str());
    return 2;
}
