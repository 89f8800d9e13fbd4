// nemo info | pack | encode | decode | merge | transform
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>

#include "cli/commands.hpp"
#include "cli/common.hpp"
#include "cli/option_values.hpp"
#include "cli/pictures.hpp"
#include "geometry/mesh.hpp"  // encode --mesh: a CAD model's surface sampled in the anchor's frame

namespace nemo::cli {

int cmd_info(int argc, char** argv) {
    const std::vector<OptionSpec> specs = {
        {"tensors", "", "list every tensor"},
        {"fingerprint", "", "also a weights file's fingerprint (reads the whole file)"},
        {"check", "", "weights: also build the model, naming every missing or mis-shaped tensor"}};
    Args a("info", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo info [--tensors] [--fingerprint] [--check] FILE\n\nWhat a weights, NeMO "
                     "or decoder-output file holds (all are safetensors files). For weights it "
                     "reads the header and config only, unless --check builds the model (encode "
                     "and decode check every tensor too).", specs))
        return 0;
    NEMO_CHECK(a.positionals().size() == 1, "give exactly one FILE (see nemo info --help)");
    const std::string path = a.positionals()[0];
    const api::File f = api::File::open(path);
    const std::string format = f.metadata("format", "(none)");
    const bool weights = format == "nemo-model";
    if (weights && a.flag("check"))  // throws listing every problem
        (void)api::Model::load(path, api::LoadOptions());
    // What NeMOs encoded with this file record and decode compares; a malformed
    // checkpoint_id or config is refused before anything is printed.
    std::optional<nlohmann::json> config;
    if (weights) config = nlohmann::json::parse(f.model_value("config"));
    std::printf("file:        %s\nformat:      %s\nfingerprint: %s\ntensors:     %zu\n",
                path.c_str(), format.c_str(),
                weights && !a.flag("fingerprint") ? "(not computed: --fingerprint)"
                                                  : api::file_fingerprint(path).c_str(),
                f.tensors());
    if (config) {
        const auto& c = (*config)["model"];
        const auto num = [&](const char* key) { return std::stoll(f.model_value(key)); };
        const int img = (*config)["dataset"]["img_size"];
        std::printf("identity:    %s\n", f.model_value("identity").c_str());
        std::printf("parameters:  %.2f M\nbackbone:    %s %s, image %d px, grid %lld\n"
                    "width d:     %lld\nencoder:     %d cross-view layers, lifting %d decoder + "
                    "%d cross + %d self, posenc %d\ndecoder:     %d decoder layers + %d cross/%d "
                    "self, head %s (%d channels), %s\n",
                    double(num("parameters")) / 1e6, c["backbone_name"].get<std::string>().c_str(),
                    c["backbone_type"].get<std::string>().c_str(), img,
                    num("patch") > 0 ? img / num("patch") : 0LL, num("width"),
                    c["encoder_layers"].get<int>(), c["lifting_decoder_layers"].get<int>(),
                    c["lifting_cross_attention_layers"].get<int>(),
                    c["lifting_self_attention_layers"].get<int>(), c["pos_enc_length"].get<int>(),
                    c["decoder_layers"].get<int>(), c["cross_attention_layers"].get<int>(),
                    c["self_attention_layers"].get<int>(), c["head_type"].get<std::string>().c_str(),
                    c["dpt_output_channel"].get<int>(), c["norm_first"].get<bool>() ? "pre-norm" : "post-norm");
        if (num("prepacked"))
            std::printf("pre-packed:  %s panels (nemo pack format %lld)\n",
                        f.model_value("packed_precision").c_str(), num("packed_version"));
    } else if (format == "nemo-object") {
        const api::Nemo o = api::Nemo::load(path);
        const api::NemoInfo i = o.info();
        std::array<double, 3> lo, hi;
        nemo_bounds(o, 1.0, lo, hi);
        std::printf("points:      %lld\nwidth d:     %lld\ntemplates:   %d\nimage size:  %d\n"
                    "model:       %s\nbounds:      [%.3f, %.3f] x [%.3f, %.3f] x [%.3f, %.3f]\n",
                    (long long)i.num_points, (long long)i.width, i.num_templates, i.image_size,
                    i.model_identity.c_str(), lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]);
        if (i.has_mesh_to_nemo) {
            const api::Similarity& mt = i.mesh_to_nemo;
            std::printf("mesh_to_nemo: scale %.6g, t (%.4f, %.4f, %.4f) (p_nemo = s R p_mesh + t)\n",
                        mt.scale, mt.translation[0], mt.translation[1], mt.translation[2]);
        }
    } else if (format == "nemo-outputs") {
        std::optional<nemo_tensor_info> pts;
        for (size_t k = 0; k < f.tensors() && !pts; ++k)
            if (const nemo_tensor_info t = f.tensor(k); std::string(t.name) == "pts3d") pts = t;
        NEMO_CHECK(pts, path, ": no tensor 'pts3d'");
        std::printf("queries:     %lld\ncrop size:   %lld\nmodel:       %s\n",
                    (long long)(pts->rank > 0 ? pts->shape[0] : 0), (long long)(pts->rank > 1 ? pts->shape[1] : 0),
                    f.metadata("model_fingerprint", "?").c_str());
    }
    if (a.flag("tensors") || (format != "nemo-model" && format != "nemo-object" &&
                              format != "nemo-outputs"))
        for (size_t k = 0; k < f.tensors(); ++k) {
            const nemo_tensor_info t = f.tensor(k);
            std::printf("  %-70s %-5s %s\n", t.name, t.dtype,
                        shape_str(std::span<const int64_t>(t.shape, size_t(t.rank))).c_str());
        }
    return 0;
}

int cmd_encode(int argc, char** argv) {
    const auto specs = with_common({
        {"weights", "W", "model weights (default: the bundled model)"},
        {"num-points", "N", "sample N points uniformly in [-1,1]^3"},
        {"seed", "S", "random seed for --num-points (default 0)"},
        {"points", "P", "safetensors file with sample_points [n,3] instead"},
        {"mesh", "M.ply", "sample the points on a CAD model's surface (PLY or OBJ; --num-points, "
                          "default 1500), in the anchor's NeMO frame"},
        {"anchor-pose", "R11,..,R33,T1,T2,T3", "with --mesh: the anchor template's mesh-to-camera "
                                               "pose (R row-major, t in mesh units)"},
        {"out", "OBJ", "the NeMO file to write"},
        {"ply", "PLY", "also write the NeMO's surface points as a PLY point cloud"},
        resize_option(),
    });
    Args a("encode", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo encode [--weights W] (--num-points N [--seed S] | --points P | "
                     "--mesh M.ply --anchor-pose R,T [--num-points N]) --out OBJ IMAGE...\n\nBuilds "
                     "a NeMO from template images; the first image is the anchor (it fixes the NeMO "
                     "frame). With --mesh the NeMO keeps \"mesh_to_nemo\" (p_nemo = s R p_mesh + t). Each "
                     "image is stretched to the model's S x S as the official load_image does "
                     "(--resize model: shorter side to S, centre crop).",
                     specs))
        return 0;
    const Reporter r = start(a);
    const std::string out = a.require("out");
    const bool mesh = a.get("mesh").has_value();
    NEMO_CHECK(mesh == a.get("anchor-pose").has_value(), "--mesh and --anchor-pose go together");
    NEMO_CHECK(mesh ? !a.get("points") : a.get("num-points").has_value() != a.get("points").has_value(),
               mesh ? "give --mesh or --points, not both" : "give exactly one of --num-points and --points");
    NEMO_CHECK(!a.positionals().empty(), "no template images given (see nemo encode --help)");
    check_writable_parent(out);
    if (auto ply = a.get("ply")) check_writable_parent(*ply);
    // Everything the user typed is checked before the (slow) model load.
    Tensor points;
    int n = 0, seed = 0;
    std::optional<geometry::MeshToNemo> frame;
    if (auto p = a.get("points")) {
        const std::vector<float> xyz = api::load_sample_points(*p);
        points = Tensor::from({int64_t(xyz.size() / 3), 3}, xyz);
    } else {
        n = a.get_int("num-points", mesh ? 1500 : 0);
        NEMO_CHECK(n >= 1, "--num-points must be >= 1, got ", n);
        seed = a.get_int("seed", 0);
        NEMO_CHECK(seed >= 0, "--seed must be >= 0, got ", seed);
    }
    if (mesh) {
        const AnchorPose anchor = anchor_pose_value(*a.get("anchor-pose"), a.command());
        const std::array<double, 9>& R = anchor.R;
        const geometry::Mesh M = geometry::read_mesh(*a.get("mesh"));
        frame = geometry::anchor_nemo_frame(M, R, anchor.t);
        points = Tensor::empty({n, 3});
        const auto samples = geometry::sample_surface(M, n, uint64_t(seed));
        for (int i = 0; i < n; ++i)
            for (int k = 0; k < 3; ++k) {
                double q = frame->t[k];
                for (int c = 0; c < 3; ++c) q += frame->scale * R[k * 3 + c] * samples[i][c];
                points.data()[i * 3 + k] = float(q);
            }
    }
    const bool official = official_resize(a);
    const std::vector<RgbImage> files = load_rgb(a.positionals());
    const api::Model& m = open_model(a, r);
    const std::vector<Tensor> images = file_inputs(files, official, m.info().image_size);
    r.progress("encoding " + std::to_string(images.size()) + " template(s)");
    api::Nemo obj = m.encode(api_images(images),
                             points.defined() ? api::EncodeOptions::points(points.values())
                                              : api::EncodeOptions::random(n, uint64_t(seed)));
    if (frame) {
        api::Similarity s{};
        s.scale = float(frame->scale);
        for (int i = 0; i < 9; ++i) s.rotation[i] = float(frame->R[i]);
        for (int i = 0; i < 3; ++i) s.translation[i] = float(frame->t[i]);
        obj.set_mesh_to_nemo(&s);
    }
    obj.save(out);
    const Tensor surface = tensor_of(obj.tensor(NEMO_SURFACE_POINTS));
    if (auto ply = a.get("ply")) {
        const std::vector<uint8_t> grey(size_t(surface.numel()), 200);
        write_cloud(*ply, surface.data(), grey.data(), size_t(surface.size(0)), false);
    }
    r.summary("encode", std::to_string(surface.size(0)) + " points from " +
                            std::to_string(images.size()) + " templates -> " + out);
    return 0;
}

int cmd_decode(int argc, char** argv) {
    const auto specs = with_common({
        {"weights", "W", "model weights (default: the bundled model)"},
        {"nemo", "OBJ", "the NeMO file"},
        {"out-dir", "DIR", "where outputs.safetensors, decode.json and pictures go"},
        {"force", "", "decode even if the NeMO was encoded with other weights"},
        {"no-pictures", "", "write no PNG pictures"},
        resize_option(),
    });
    Args a("decode", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo decode [--weights W] --nemo OBJ --out-dir DIR IMAGE...\n\n"
                     "Dense predictions for each query image: DIR/outputs.safetensors (pts3d, conf, "
                     "depth_scaled, depth_scaled_conf, mask, mask_full; one row per image),\n"
                     "DIR/decode.json, and per image queryK_masks.png (red amodal, green modal), "
                     "queryK_conf.png, queryK_pointmap.png. Each image is stretched to the model's S x S as the "
                     "official load_image does (--resize model: shorter side to S, centre crop).", specs))
        return 0;
    const Reporter r = start(a);
    const std::string nemo_path = a.require("nemo"), dir = a.require("out-dir");
    NEMO_CHECK(!a.positionals().empty(), "no query images given (see nemo decode --help)");
    const bool official = official_resize(a);
    const std::vector<RgbImage> files = load_rgb(a.positionals());
    const api::Nemo obj = api::Nemo::load(nemo_path);
    const api::Model& m = open_model(a, r);
    const std::vector<Tensor> images = file_inputs(files, official, m.info().image_size);
    make_dir(dir);
    r.progress("decoding " + std::to_string(images.size()) + " query image(s)");
    Stopwatch w;
    const api::Outputs maps = m.decode(obj, api_images(images), api::DecodeOptions::forced(a.flag("force")));
    const double decode_s = w.seconds();
    maps.save(dir + "/outputs.safetensors");

    const api::ModelInfo info = m.info();
    nlohmann::json j;
    j["outputs"] = dir + "/outputs.safetensors";
    j["images"] = a.positionals();
    j["model_fingerprint"] = info.identity;
    j["nemo_fingerprint"] = api::file_fingerprint(nemo_path);
    j["timings"] = {{"decode_s", decode_s}, {"total_s", r.total.seconds()}};
    if (!a.flag("no-pictures")) {
        const Tensor pts3d = tensor_of(maps.map(NEMO_MAP_PTS3D)), conf = tensor_of(maps.map(NEMO_MAP_CONF)),
                     mask = tensor_of(maps.map(NEMO_MAP_MASK)), mask_full = tensor_of(maps.map(NEMO_MAP_MASK_FULL));
        for (size_t i = 0; i < images.size(); ++i) {
            const int64_t k = int64_t(i);
            const Tensor crop = square_image(api::model_view(m, api_images({images[i]})[0]), info.image_size);
            const std::string base = dir + "/query" + std::to_string(i);
            save_png(base + "_masks.png", mask_overlay(crop, mask[k], mask_full[k]));
            save_png(base + "_conf.png", colour_map(conf[k]));
            save_png(base + "_pointmap.png", pointmap_rgb(pts3d[k], conf[k]));
        }
    }
    write_json(dir + "/decode.json", j);
    r.summary("decode", std::to_string(images.size()) + " queries -> " + dir);
    return 0;
}

int cmd_pack(int argc, char** argv) {
    const auto specs = with_common({
        {"weights", "W", "model weights to pack (default: the bundled model)"},
        {"out", "FILE", "the pre-packed weights file"},
    });
    Args a("pack", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo pack [--weights W] [--precision f32|bf16|int8] --out FILE\n\n"
                     "Writes a pre-packed copy of a weights file: what loading computes "
                     "(packed panels, folded LayerScale and BatchNorm, Winograd and fused DPT "
                     "weights) stored 64-byte aligned, so loading the copy maps it instead. "
                     "Every command takes it as --weights; it loads in the precision it was "
                     "packed with, gives the same numbers as W, and NeMOs of either file "
                     "decode with the other. The copy serves every CPU this engine builds "
                     "for; pack again after upgrading the engine if it says so.",
                  specs))
        return 0;
    const Reporter r = start(a);
    const std::string out = a.require("out");
    NEMO_CHECK(a.positionals().empty(), "nemo pack takes no positional arguments (see --help)");
    check_writable_parent(out);
    const std::string path = weights_path(a);
    NEMO_CHECK(std::filesystem::exists(path), path, ": no such weights file");
    NEMO_CHECK(std::filesystem::weakly_canonical(path) != std::filesystem::weakly_canonical(out),
               "--out ", out, " is the weights file itself");
    const nemo_precision precision = a.get("precision") ? precision_value(a, "precision") : NEMO_PRECISION_F32;
    r.progress("packing " + path + " (" + std::string(api::precision_name(precision)) + ")");
    api::Model::pack(path, out, api::LoadOptions(precision, a.get_int("threads", 0)));
    r.summary("pack", path + " -> " + out + " (" +
                          std::to_string(std::filesystem::file_size(out) >> 20) + " MiB)");
    return 0;
}

int cmd_merge(int argc, char** argv) {
    const auto specs = with_common({
        {"weights", "W", "model weights (default: the bundled model)"},
        {"out", "OBJ", "the merged NeMO file"},
        {"force", "", "merge NeMOs encoded with other weights"},
    });
    Args a("merge", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo merge [--weights W] --out OBJ A.nemo B.nemo...\n\nConcatenates "
                     "NeMOs of the same object and anchor (their points, in order).", specs))
        return 0;
    const Reporter r = start(a);
    const std::string out = a.require("out");
    NEMO_CHECK(a.positionals().size() >= 2, "give at least two NeMO files to merge");
    check_writable_parent(out);
    std::vector<api::Nemo> objs;
    for (const auto& p : a.positionals()) objs.push_back(api::Nemo::load(p));
    std::vector<const api::Nemo*> list;
    for (const api::Nemo& o : objs) list.push_back(&o);
    const api::Model& m = open_model(a, r);
    const api::Nemo merged = m.concat(list, a.flag("force"));
    merged.save(out);
    r.summary("merge", std::to_string(merged.num_points()) + " points -> " + out);
    return 0;
}

int cmd_transform(int argc, char** argv) {
    const auto specs = with_common({
        {"weights", "W", "model weights (default: the bundled model)"},
        {"nemo", "OBJ", "the NeMO file"},
        {"out", "OBJ2", "the transformed NeMO file"},
        {"rotation", "R", "row-major 3x3 rotation, 9 comma-separated numbers"},
        {"axis-angle", "RX,RY,RZ", "rotation as an axis-angle vector (radians)"},
        {"translation", "TX,TY,TZ", "translation (default 0,0,0)"},
        {"scale", "S", "uniform scale (default 1)"},
        {"force", "", "transform a NeMO encoded with other weights"},
    });
    Args a("transform", specs, argc, argv, 2);
    if (show_help(a, "usage: nemo transform [--weights W] --nemo OBJ --out OBJ2 [--rotation R | "
                     "--axis-angle RX,RY,RZ] [--translation T] [--scale S]\n\nMoves the NeMO's points "
                     "p -> scale * R p + t and recomputes features_3d_updated.", specs))
        return 0;
    const Reporter r = start(a);
    const std::string in = a.require("nemo"), out = a.require("out");
    check_writable_parent(out);
    NEMO_CHECK(!(a.get("rotation") && a.get("axis-angle")),
               "give at most one of --rotation and --axis-angle");
    api::Similarity T{{1, 0, 0, 0, 1, 0, 0, 0, 1}, {0, 0, 0}, 1};
    if (a.get("rotation")) {
        const auto v = a.get_list("rotation", 9);
        for (int i = 0; i < 9; ++i) T.rotation[i] = float(v[i]);
    } else if (a.get("axis-angle")) {
        const auto r3 = a.get_list("axis-angle", 3);
        const auto R = api::axis_angle_to_rotation({r3[0], r3[1], r3[2]});
        for (int i = 0; i < 9; ++i) T.rotation[i] = float(R[i]);
    }
    if (a.get("translation")) {
        const auto t = a.get_list("translation", 3);
        for (int i = 0; i < 3; ++i) T.translation[i] = float(t[i]);
    }
    T.scale = float(a.get_double("scale", 1.0));
    NEMO_CHECK(T.scale > 0, "--scale must be positive, got ", T.scale);
    const api::Nemo obj = api::Nemo::load(in);
    const api::Model& m = open_model(a, r);
    m.transform(obj, T, a.flag("force")).save(out);
    r.summary("transform", in + " -> " + out);
    return 0;
}

}  // namespace nemo::cli
