#!/usr/bin/python3
"""The official loader's 8-bit pixels, reproduced exactly (issue 28; reference-model.md
section 2): every image the library makes from a file equals Pillow's, value for value.

  test_pillow_path.py PROBE [NEMO]

PROBE is tests/image/image_probe (the library's load_image, resize_pil, file_input,
frame_input, box_input). The photos are made here with Debian's Pillow: noisy, high
resolution for their file size, with EXIF orientation tags, as JPEG (4:2:0, 4:2:2, 4:4:4,
progressive, grey, CMYK) and PNG (RGB, RGBA, LA, L, P with transparency, 1-bit, 2-bit,
16-bit grey with and without tRNS, 16-bit RGB) and BMP. With NEMO (and python3-torch), `nemo encode` / `nemo decode` on such photos
against the PyTorch reference fed through the official loader (Pillow open, convert, resize,
ToTensor), on both golden models: every NeMO tensor and map within 1e-4 relative
(max |a - b| / max |b|), features_3d_updated within 1e-3.
"""
import os
import struct
import subprocess
import sys
import tempfile
import zlib

import numpy as np
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..", "..")
BICUBIC = Image.Resampling.BICUBIC
failures = []


def photo(w, h, seed):
    """Smooth shapes, edges and strong noise: every decoder and filter path gets work."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.stack([127 + 100 * np.sin(x / (7 + 5 * c) + y / (11 + 3 * c) + c) for c in range(3)], -1)
    for _ in range(6):
        cx, cy, r = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(3, max(w, h) / 3)
        img[(x - cx) ** 2 + (y - cy) ** 2 < r * r] = rng.uniform(0, 255, 3)
    img += rng.normal(0, 25, img.shape)
    return Image.fromarray(np.clip(img, 0, 255).astype(np.uint8), "RGB")


def exif(orientation):
    e = Image.Exif()
    e[0x0112] = orientation
    return e


def pil_rgb(path):
    with Image.open(path) as im:
        return im.convert("RGB")


def run_probe(probe, jobs):
    """jobs: (op, in, args, expected PIL image); returns nothing, records failures."""
    with tempfile.TemporaryDirectory() as tmp:
        lines, outs = [], []
        for i, (op, src, args, _) in enumerate(jobs):
            out = os.path.join(tmp, f"{i}.raw")
            outs.append(out)
            lines.append(" ".join([op, src, out] + [str(a) for a in args]))
        r = subprocess.run([probe], input="\n".join(lines) + "\n", text=True, capture_output=True)
        if r.returncode != 0:
            failures.append(f"image_probe failed: {r.stderr.strip()}")
            return
        for (op, src, args, want), out, line in zip(jobs, outs, lines):
            want = np.asarray(want.convert("RGB"), dtype=np.uint8)
            got = np.fromfile(out, dtype=np.uint8)
            if got.size != want.size:
                failures.append(f"{line}: {got.size} values, Pillow has {want.size}")
                continue
            got = got.reshape(want.shape)
            d = np.abs(got.astype(int) - want.astype(int))
            if d.any():
                failures.append(f"{os.path.basename(src)} {op} {args}: {np.count_nonzero(d)} of "
                                f"{d.size} values differ from Pillow's (max {d.max()})")
        print(f"{len(jobs)} images against Pillow {Image.__version__}")


def write_png(path, rows, bit_depth, colour_type, trns=None):
    """A PNG Pillow cannot write (16-bit RGB, 2-bit grey, 16-bit grey with tRNS): rows of
    raw sample bytes."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    h, w = len(rows), rows.width
    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, colour_type, 0, 0, 0)
    raw = b"".join(b"\0" + r for r in rows.data)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + (chunk(b"tRNS", trns) if trns else b"")
                + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


class Rows:
    def __init__(self, width, data):
        self.width, self.data = width, data

    def __len__(self):
        return len(self.data)


def make_files(tmp):
    """Photo files of several sizes, aspect ratios and kinds; returns their paths."""
    files = []

    def save(im, name, **kw):
        p = os.path.join(tmp, name)
        im.save(p, **kw)
        files.append(p)

    save(photo(1024, 768, 1), "land.jpg", quality=90, exif=exif(6))
    save(photo(600, 900, 2), "portrait.jpg", quality=75, exif=exif(8))
    save(photo(777, 777, 3), "square.jpg", quality=95, subsampling=0)  # 4:4:4
    save(photo(641, 359, 4), "odd422.jpg", quality=85, subsampling=1, exif=exif(3))
    save(photo(501, 333, 5), "progressive.jpg", quality=80, progressive=True)
    save(photo(433, 287, 6).convert("L"), "grey.jpg", quality=90)
    save(photo(301, 203, 7).convert("CMYK"), "cmyk.jpg", quality=90)
    save(photo(17, 9, 8), "tiny.jpg", quality=70)
    save(photo(640, 480, 9), "rgb.png", exif=exif(6))
    rgba = photo(300, 451, 10)
    rgba.putalpha(Image.fromarray(np.random.default_rng(1).integers(0, 256, (451, 300), dtype=np.uint8)))
    save(rgba, "rgba.png")
    save(rgba.convert("LA"), "la.png")
    save(photo(257, 129, 11).convert("L"), "grey.png")
    pal = photo(199, 301, 12).convert("P", palette=Image.Palette.ADAPTIVE, colors=77)
    save(pal, "palette.png", transparency=5)
    save(photo(123, 77, 13).convert("1"), "bit.png")
    depth = np.random.default_rng(2).integers(0, 700, (97, 131)).astype(np.uint16)  # some > 255
    save(Image.fromarray(depth), "grey16.png")
    save(photo(211, 97, 14), "rgb.bmp")
    rng = np.random.default_rng(3)
    rgb16 = rng.integers(0, 65536, (45, 67, 3)).astype(">u2")
    write_png(os.path.join(tmp, "rgb16.png"), Rows(67, [r.tobytes() for r in rgb16]), 16, 2)
    grey2 = rng.integers(0, 256, (33, 10), dtype=np.uint8)  # 40 two-bit samples per row
    write_png(os.path.join(tmp, "grey2.png"), Rows(40, [r.tobytes() for r in grey2]), 2, 0)
    write_png(os.path.join(tmp, "grey16-trns.png"), Rows(131, [r.astype(">u2").tobytes() for r in depth]),
              16, 0, struct.pack(">H", 300))
    files += [os.path.join(tmp, n) for n in ("rgb16.png", "grey2.png", "grey16-trns.png")]
    return files


def pillow_checks(probe, tmp):
    files = make_files(tmp)
    jobs = [("decode", p, [], pil_rgb(p)) for p in files]
    for p in files:  # the loaders: file (stretch), frame (centre square), box (cut, padded)
        im = pil_rgb(p)
        w, h = im.size
        for S in (224, 32, 28):
            jobs.append(("file", p, [S], im.resize((S, S), BICUBIC)))
        s = min(w, h)
        left, top = (w - s) // 2, (h - s) // 2
        jobs.append(("frame", p, [224], im.crop((left, top, left + s, top + s)).resize((224, 224), BICUBIC)))
        x0, y0, side = w // 3, -h // 5, max(3, (2 * s) // 3)  # partly above the image: black there
        jobs.append(("box", p, [x0, y0, side, 224],
                     im.crop((x0, y0, x0 + side, y0 + side)).resize((224, 224), BICUBIC)))
    # Resampling alone: up and down, odd sizes, factors 1.01 to 20, one-pixel images and
    # sides, each axis alone (Pillow skips an axis whose size is unchanged).
    rng = np.random.default_rng(5)
    sizes = [(1, 1), (1, 7), (9, 1), (2, 3), (37, 23), (101, 100), (640, 19), (400, 400)]
    for k, (w, h) in enumerate(sizes):
        src = os.path.join(tmp, f"src{k}.png")
        im = Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), "RGB")
        im.save(src)
        targets = {(w, h), (1, 1), (w, 5 * h + 3), (3 * w + 1, h), (7, 11)}
        for f in (1.01, 1.5, 2.0, 3.7, 20.0):
            targets |= {(max(1, round(w * f)), max(1, round(h * f))),
                        (max(1, round(w / f)), max(1, round(h / f))),
                        (max(1, round(w / f)), h), (w, max(1, round(h * f)))}
        jobs += [("resize", src, [a, b], im.resize((a, b), BICUBIC)) for a, b in sorted(targets)]
    run_probe(probe, jobs)


def rel(got, want):
    scale = float(np.abs(want).max())
    return float(np.abs(got - want).max()) / (scale if scale > 0 else 1.0)


KEYS = ("surface_points", "features_3d", "features_3d_updated", "distances", "gradients",
        "pts3d", "conf", "depth_scaled", "depth_scaled_conf", "mask", "mask_full")


def compare(nemo, tmp, paths, model, extra=()):
    """Errors of nemo encode + decode of the image files `paths` against the reference fed
    through the official loader, on golden model `model`: {tensor: error}."""
    import torch
    sys.path.insert(0, os.path.join(ROOT, "tests", "reference"))
    sys.path.insert(0, os.path.join(ROOT, "weights"))
    import make_golden as G
    import safetensors_io as st
    torch.set_num_threads(2)
    weights = os.path.join(ROOT, "tests", "golden", model, "model.safetensors")
    ref = G.model_from_file(weights)
    S = ref.arch.img_size
    points = st.load(os.path.join(ROOT, "tests", "golden", model, "inputs.safetensors"))[0]["sample_points"]
    pts_file = os.path.join(tmp, f"{model}_points.safetensors")
    st.save(pts_file, {"sample_points": points})
    # The official loader: PIL open + convert("RGB"), Resize((S, S), BICUBIC) on the PIL
    # image, ToTensor (/255).
    x = torch.stack([torch.from_numpy(np.asarray(pil_rgb(p).resize((S, S), BICUBIC), dtype=np.float32) / 255.0)
                     for p in paths])
    enc = ref.encode(x, points)
    dec = ref.decode(x, enc["features_3d_updated"])
    nemo_file, out_dir = os.path.join(tmp, f"{model}.nemo"), os.path.join(tmp, model)
    for cmd in ([nemo, "encode", "--weights", weights, "--points", pts_file, "--out", nemo_file, *paths],
                [nemo, "decode", "--weights", weights, "--nemo", nemo_file, "--out-dir", out_dir,
                 "--no-pictures", *paths]):
        r = subprocess.run(cmd + ["--quiet", *extra], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()}")
    got = {**st.load(nemo_file)[0], **st.load(os.path.join(out_dir, "outputs.safetensors"))[0]}
    errors = {}
    for key in KEYS:
        want = (dec if key in dec else enc)[key].numpy()
        errors[key] = rel(got[key].numpy().reshape(want.shape), want)
    return errors


def end_to_end(nemo, tmp):
    """nemo encode / decode on photos against the reference through the official loader."""
    try:
        import torch  # noqa: F401
    except ImportError:
        print("python3-torch not installed: end-to-end part skipped")
        return
    photos = {"square.jpg": photo(900, 900, 21), "wide.jpg": photo(1200, 800, 22),
              "tall.png": photo(480, 700, 23)}
    for name, im in photos.items():
        im.save(os.path.join(tmp, name), **({"quality": 90, "exif": exif(6)} if name.endswith(".jpg") else {}))
    paths = [os.path.join(tmp, n) for n in photos]
    for model in ("postnorm_posenc", "prenorm_bnout"):
        try:
            errors = compare(nemo, tmp, paths, model)
        except RuntimeError as e:
            failures.append(str(e))
            return
        for key, err in errors.items():
            bound = 1e-3 if key == "features_3d_updated" else 1e-4
            print(f"{model:16s} {key:20s} {err:.2e} (bound {bound:.0e})")
            if not err <= bound:
                failures.append(f"{model} {key}: error {err:.3e} exceeds {bound:.0e}")


def main():
    if len(sys.argv) not in (2, 3):
        print(__doc__, file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        pillow_checks(sys.argv[1], tmp)
        if len(sys.argv) == 3:
            end_to_end(sys.argv[2], tmp)
    if failures:
        print("\n".join(["FAILED:"] + failures), file=sys.stderr)
        return 1
    print("pillow path: 0 differing values" + ("; end to end within bounds" if len(sys.argv) == 3 else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
