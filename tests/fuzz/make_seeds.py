#!/usr/bin/python3
"""Writes the fuzz seed corpora (tiny, committed): corpus/safetensors,
corpus/nemo_object, corpus/config, corpus/image, corpus/mesh, corpus/depth,
corpus/prepacked, corpus/bop, corpus/options; and the regression inputs of the findings of
issue 27 (regressions/mesh, depth, image, prepacked, bop), each a file that once hung, over-allocated or was undefined
behaviour. The safetensors seeds come from the Python
reference writer (an independent
implementation), so tests/unit/test_safetensors.cpp also reads small.safetensors to check
interoperability. Run: /usr/bin/python3 tests/fuzz/make_seeds.py"""
import io
import json
import os
import struct
import sys
import zlib

import torch
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "weights"))
import safetensors_io  # noqa: E402

CONFIG = {
    "dataset": {"img_size": 224},
    "model": {
        "backbone_name": "dinov2", "backbone_type": "vitb14", "backbone_out_dim": 768,
        "pos_enc_length": 36, "encoder_layers": 2, "lifting_decoder_layers": 1,
        "lifting_cross_attention_layers": 1, "lifting_self_attention_layers": 1,
        "norm_first": False, "use_flash_attn": False, "decoder_layers": 2,
        "cross_attention_layers": 1, "self_attention_layers": 1, "head_type": "dpt",
        "dpt_output_channel": 8, "dpt_depth_mode": ["tanh", "-inf", "inf"],
        "dpt_conf_mode": ["exp", 1, "inf"], "patch_size": 14,
    },
}


def out(*parts):
    p = os.path.join(HERE, "corpus", *parts)
    os.makedirs(os.path.dirname(p), exist_ok=True)
    return p


def main():
    # x = (i - 5.5) / 3 for i < 12, in the dtypes the reader supports.
    x = (torch.arange(12, dtype=torch.float32) - 5.5) / 3
    safetensors_io.save(out("safetensors", "small.safetensors"),
                        [("f32", x.reshape(3, 4)), ("f16", x.reshape(2, 6)),
                         ("bf16", x.reshape(12)), ("scalar", torch.tensor(2.5))],
                        metadata={"format": "nemo-model", "config": json.dumps(CONFIG)},
                        dtypes={"f32": "F32", "f16": "F16", "bf16": "BF16", "scalar": "F32"})
    safetensors_io.save(out("safetensors", "empty.safetensors"), [])

    # A NeMO object of 3 points, width 4 (interfaces.md: tensors and metadata).
    g = torch.Generator().manual_seed(0)
    n, d = 3, 4
    grad = torch.randn(n, 3, generator=g)
    nemo = [("surface_points", torch.rand(n, 3, generator=g) * 2 - 1),
            ("features_3d", torch.randn(n, d, generator=g)),
            ("features_3d_updated", torch.randn(n, d, generator=g)),
            ("sample_points", torch.rand(n, 3, generator=g) * 2 - 1),
            ("distances", torch.rand(n, 1, generator=g)),
            ("gradients", grad / grad.norm(dim=1, keepdim=True))]
    safetensors_io.save(out("nemo_object", "small.nemo"), nemo,
                        metadata={"format": "nemo-object", "version": "1",
                                  "model_fingerprint": "0123456789abcdef", "num_templates": "2",
                                  "image_size": "224"})

    with open(out("config", "config.json"), "w") as f:
        json.dump(CONFIG, f)
    with open(out("config", "bad_type.json"), "w") as f:
        bad = json.loads(json.dumps(CONFIG))
        bad["model"]["encoder_layers"] = "2"
        json.dump(bad, f)

    rgb = Image.new("RGB", (8, 6))
    rgb.putdata([(x * 30, y * 40, (x + y) * 15) for y in range(6) for x in range(8)])
    for name, img, fmt, kw in [
        ("rgb.png", rgb, "PNG", {}),
        ("grey.png", rgb.convert("L"), "PNG", {}),
        ("rgba.png", rgb.convert("RGBA"), "PNG", {}),
        ("palette.png", rgb.convert("P"), "PNG", {}),
        ("rgb.jpg", rgb, "JPEG", {"quality": 90}),
        ("progressive.jpg", rgb, "JPEG", {"quality": 90, "progressive": True}),
        ("rgb.bmp", rgb, "BMP", {}),
    ]:
        buf = io.BytesIO()
        img.save(buf, fmt, **kw)
        with open(out("image", name), "wb") as f:
            f.write(buf.getvalue())

    meshes()
    depth_and_png()
    prepacked()
    bop()
    options()


def write(kind, name, data):
    with open(out(kind, name), "wb") as f:
        f.write(data)


def regression(target, name, data):
    p = os.path.join(HERE, "regressions", target, name)
    os.makedirs(os.path.dirname(p), exist_ok=True)
    with open(p, "wb") as f:
        f.write(data)


def meshes():
    # A tetrahedron in each format the reader takes.
    v = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
    f = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]

    def header(fmt, extra=""):
        return (f"ply\nformat {fmt} 1.0\ncomment seed\nelement vertex 4\nproperty float x\n"
                f"property float y\nproperty float z\n{extra}element face 4\n"
                "property list uchar int vertex_indices\nend_header\n").encode()
    ascii_body = "".join(f"{x} {y} {z}\n" for x, y, z in v) + "".join(f"3 {a} {b} {c}\n" for a, b, c in f)
    write("mesh", "tetra_ascii.ply", header("ascii") + ascii_body.encode())
    for fmt, e in (("binary_little_endian", "<"), ("binary_big_endian", ">")):
        body = b"".join(struct.pack(e + "3f", *p) for p in v) + b"".join(struct.pack(e + "B3i", 3, *t) for t in f)
        write("mesh", f"tetra_{fmt}.ply", header(fmt) + body)
    # a double-precision quad with an extra property and a short-count list
    quad = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
            b"property double z\nproperty uchar red\nelement face 1\nproperty list ushort uint vertex_index\n"
            b"end_header\n" + b"".join(struct.pack("<3dB", x, y, 0.5, 7) for x, y in ((0, 0), (1, 0), (1, 1), (0, 1)))
            + struct.pack("<H4I", 4, 0, 1, 2, 3))
    write("mesh", "quad_double.ply", quad)
    obj = "# seed\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in v) + "f 1 3 2\nf 1/1 2/2 4/4\nf -4//1 -1//1 -2//1\nf 2 3 4\n"
    write("mesh", "tetra.obj", obj.encode())
    # Findings: elements without properties and a 2^31 count, on a few lines (each line
    # looped 2^31 times); headers announcing 2^40 vertices or faces.
    regression("mesh", "ply-empty-elements-2e31.ply",
               b"ply\nformat ascii 1.0\n" + b"element a 2147483648\n" * 4 + b"end_header\n")
    regression("mesh", "ply-2e40-vertices.ply", header("ascii").replace(b"vertex 4", b"vertex 1099511627776"))
    regression("mesh", "ply-2e40-faces.ply", header("binary_little_endian").replace(b"face 4", b"face 1099511627776"))


def png_chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def depth_and_png():
    img = Image.new("I;16", (7, 5))
    img.putdata([(x * 997 + y * 131) % 65536 for y in range(5) for x in range(7)])
    buf = io.BytesIO()
    img.save(buf, "PNG")
    write("depth", "depth16.png", buf.getvalue())
    buf = io.BytesIO()
    Image.new("L", (4, 3), 9).save(buf, "PNG")
    write("depth", "grey8.png", buf.getvalue())  # refused: 8 bits
    # Finding: a PNG whose second IDAT declares 1 GiB: stb grew its buffer to 2 GiB.
    sig = b"\x89PNG\r\n\x1a\n"
    ihdr = png_chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 16, 0, 0, 0, 0))
    idat = png_chunk(b"IDAT", zlib.compress(b"\x00\x00\x00")[:4])
    big = struct.pack(">I", 1 << 30) + b"IDAT"
    for target in ("depth", "image"):
        regression(target, "png-idat-declares-1gib.png", sig + ihdr + idat + big + b"\x00" * 8)


def prepacked():
    """A pre-packed record by hand (weights/prepacked.hpp): panels of 32 rows, f32 [3, 5]
    (1 panel x 5 x 4 bytes) and bf16 [2, 3] (1 panel x 4 x 2 bytes), a norm kept as is."""
    record = {"version": 1, "panel": 32, "precision": "f32", "identity": "checkpoint:seed",
              "ints": {"enc.heads": [4, 2]}, "folded": {"enc.ls": [768]},
              "weights": {"w": [3, 5, "f32"], "wb": [2, 3, "bf16"]}}
    tensors = [("w", torch.arange(32 * 5, dtype=torch.float32) / 7), ("wb", torch.ones(32 * 4) / 3),
               ("norm", torch.linspace(-1, 1, 4))]
    dts = {"w": "F32", "wb": "BF16", "norm": "F32"}

    def save(path, rec):
        os.makedirs(os.path.dirname(path), exist_ok=True)
        safetensors_io.save(path, tensors, metadata={"format": "nemo-model", "nemo_packed": json.dumps(rec)},
                            dtypes=dts)
    save(out("prepacked", "record.safetensors"), record)
    # Findings: JSON floats where integers belong (get<int> on them is undefined), a panel
    # size whose storage_bytes overflows to a 0-byte panel.
    for name, edit in (("version-1e10", lambda r: r.update(version=1e10)),
                       ("ints-1e20", lambda r: r["ints"].update(a=[1e20])),
                       ("weights-k-1e20", lambda r: r["weights"].update(w=[1, 1e20, "f32"])),
                       ("weights-k-2e61", lambda r: r["weights"].update(w=[32, 2305843009213693952, "f32"]))):
        rec = json.loads(json.dumps(record))
        edit(rec)
        save(os.path.join(HERE, "regressions", "prepacked", name + ".safetensors"), rec)


def bop():
    """BOP files as nemo bop reads them (cli/bop_io.hpp): a targets file, a scene_camera.json;
    and the findings of issue 27's first pass: an inst_count of 2^31 - 1 (a failure entry per
    missing instance filled memory), cam_K and depth_scale of the wrong type (nlohmann's bare
    type_error, naming no file)."""
    targets = [{"scene_id": 1, "im_id": 3, "obj_id": 5, "inst_count": 2}, {"scene_id": 1, "im_id": 4, "obj_id": 5}]
    camera = {"3": {"cam_K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1], "depth_scale": 0.1},
              "4": {"cam_K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1]}}
    write("bop", "targets.json", json.dumps(targets).encode())
    write("bop", "scene_camera.json", json.dumps(camera).encode())
    regression("bop", "targets-inst-count-2e31.json", json.dumps(
        [{"scene_id": 1, "im_id": 3, "obj_id": 5, "inst_count": 2147483647}]).encode())
    regression("bop", "camera-cam-k-strings.json", json.dumps({"0": {"cam_K": ["572.4"] * 9}}).encode())
    regression("bop", "camera-depth-scale-string.json", json.dumps(
        {"0": {"cam_K": camera["3"]["cam_K"], "depth_scale": "0.1"}}).encode())


def options():
    """Option values as typed (cli/option_values.hpp), one per line: intrinsics, a square box,
    an anchor pose (identity rotation), a frame glob."""
    write("options", "typical.txt", b"572.4,573.6,325.3,242\n10,20,110,120\n1,0,0,0,1,0,0,0,1,0,0,500\n*.png\n")
    write("options", "glob-classes.txt", b"[ab].[pj]*g\n?.png\n")


if __name__ == "__main__":
    main()
