"""The official loaders (nemolib.utils load_image, load_images, image_to_tensor,
center_crop) through nemo_cpp: Pillow's pixels value for value on the photo files of
tests/image/test_pillow_path.py, and the files' NeMO and maps equal to the nemo command's
(default --resize official)."""
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import BUNDLED, ROOT, relative_l2

Image = pytest.importorskip("PIL.Image")
sys.path.insert(0, os.path.join(ROOT, "tests", "image"))
import test_pillow_path as photos  # noqa: E402  (its photo files and Pillow's reading of them)

BICUBIC = Image.Resampling.BICUBIC
# torchvision's Normalize defaults of the official image_to_tensor(normalize=True).
MEAN = np.array([0.485, 0.456, 0.406], np.float32)[:, None, None]
STD = np.array([0.229, 0.224, 0.225], np.float32)[:, None, None]


def tensor(pil):
    """A PIL RGB image as the official ToTensor gives it, [1, 3, H, W] = v / 255."""
    return (np.asarray(pil, np.float32) / np.float32(255)).transpose(2, 0, 1)[None]


def differing(got, want):
    """8-bit values that differ: `got` must be v / 255 of bytes v (as ToTensor makes them),
    then equal floats are equal bytes."""
    assert got.shape == want.shape and got.dtype == np.float32
    v = np.rint(got * 255)
    assert ((v >= 0) & (v <= 255)).all() and np.array_equal(v.astype(np.float32) / np.float32(255), got)
    return int(np.count_nonzero(v.astype(np.uint8) != np.rint(want * 255).astype(np.uint8)))


def test_loaders_give_pillows_pixels(nemo_cpp, tmp_path):
    files = photos.make_files(str(tmp_path))
    checked, bad = 0, []
    for path in files:
        im = photos.pil_rgb(path)
        w, h = im.size
        s = min(w, h)
        left, top = (w - s) // 2, (h - s) // 2
        x0, y0, side = w // 3, -h // 5, max(3, (2 * s) // 3)  # partly above the image
        pixels = np.asarray(im)
        cases = [
            ("load_image 64", nemo_cpp.load_image(path, 64), tensor(im.resize((64, 64), BICUBIC))),
            ("load_image 28", nemo_cpp.load_image(path, size=28), tensor(im.resize((28, 28), BICUBIC))),
            ("own size", nemo_cpp.load_image(path, None), tensor(im)),
            ("centre", nemo_cpp.load_image(path, 33, crop="centre"),
             tensor(im.crop((left, top, left + s, top + s)).resize((33, 33), BICUBIC))),
            ("box", nemo_cpp.load_image(path, 40, crop=(x0, y0, side)),
             tensor(im.crop((x0, y0, x0 + side, y0 + side)).resize((40, 40), BICUBIC))),
            ("image_to_tensor", nemo_cpp.image_to_tensor(pixels, 64), tensor(im.resize((64, 64), BICUBIC))),
            ("frame", nemo_cpp.image_to_tensor(nemo_cpp.center_crop(pixels), 32),
             tensor(im.crop((left, top, left + s, top + s)).resize((32, 32), BICUBIC))),
        ]
        for name, got, want in cases:
            checked += want.size
            if differing(got, want):
                bad.append(f"{os.path.basename(path)} {name}: {differing(got, want)} values differ")
    assert not bad, bad
    print(f"{checked} values of {len(files)} files: 0 differ from Pillow {Image.__version__}'s")

    # load_images stacks; normalize is torchvision's (v - mean) / std in float32.
    both = nemo_cpp.load_images(files[:2], 24)
    assert both.shape == (2, 3, 24, 24)
    np.testing.assert_array_equal(both[1], nemo_cpp.load_image(files[1], 24)[0])
    np.testing.assert_array_equal(nemo_cpp.load_image(files[0], 24, "cpu", True),
                                  (both[:1] - MEAN) / STD)
    # A PIL image is taken as its pixels; the official center_crop's square.
    np.testing.assert_array_equal(nemo_cpp.image_to_tensor(photos.pil_rgb(files[0]), 24), both[:1])
    a = np.arange(5 * 8).reshape(5, 8)
    np.testing.assert_array_equal(nemo_cpp.center_crop(a), a[:, 1:6])
    np.testing.assert_array_equal(nemo_cpp.center_crop(a.T), a.T[1:6])


def test_loader_errors(nemo_cpp, tmp_path):
    with pytest.raises(OSError, match="no_such.png"):
        nemo_cpp.load_image(str(tmp_path / "no_such.png"))
    junk = tmp_path / "junk.jpg"
    junk.write_bytes(b"\xff\xd8\xff not a jpeg")
    with pytest.raises(OSError, match="junk.jpg"):
        nemo_cpp.load_image(str(junk))
    rgb = np.zeros((10, 12, 3), np.uint8)
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        nemo_cpp.image_to_tensor(rgb[..., :2])
    with pytest.raises(ValueError, match="uint8"):
        nemo_cpp.image_to_tensor(rgb.astype(np.float32))
    with pytest.raises(ValueError, match="side is 0"):
        nemo_cpp.image_to_tensor(rgb, 0)
    with pytest.raises(ValueError, match="box_side is 0"):
        nemo_cpp.image_to_tensor(rgb, 8, crop=(1, 1, 0))
    with pytest.raises(ValueError, match="crop"):
        nemo_cpp.image_to_tensor(rgb, 8, crop="center")
    with pytest.raises(ValueError, match="crop needs a size"):
        nemo_cpp.load_image(str(junk), None, crop="centre")
    with pytest.raises(ValueError, match="CPU"):
        nemo_cpp.image_to_tensor(rgb, 8, device="cuda:0")


def test_files_encode_and_decode_as_the_cli(bundled, nemo_cpp, tmp_path):
    """nemo encode / decode of photo files (default --resize official) equal the module's
    encode_images / decode_images of load_images of the same files, in-process."""
    paths = []
    for k, (w, h) in enumerate([(150, 100), (90, 130)]):
        paths.append(str(tmp_path / f"t{k}.{'jpg' if k else 'png'}"))
        photos.photo(w, h, 30 + k).save(paths[-1])
    cli = os.environ.get("NEMO_CLI", os.path.join(ROOT, "build", "nemo"))
    nemo_path, out_dir = str(tmp_path / "cli.nemo"), str(tmp_path / "dec")
    for cmd in (["encode", "--num-points", "100", "--seed", "3", "--out", nemo_path],
                ["decode", "--nemo", nemo_path, "--out-dir", out_dir, "--no-pictures"]):
        subprocess.run([cli, *cmd, "--weights", BUNDLED, "--quiet", *paths], check=True,
                       capture_output=True)
    images = nemo_cpp.load_images(paths, bundled.image_size)[None]
    ours = bundled.encode_images(images, 100, seed=3)
    theirs = nemo_cpp.load_nemo(nemo_path)
    for key in ["surface_points", "features_3d", "features_3d_updated", "distances", "gradients"]:
        np.testing.assert_array_equal(ours[key], theirs[key], err_msg=key)
    sys.path.insert(0, os.path.join(ROOT, "weights"))
    import safetensors_io

    maps = safetensors_io.load(os.path.join(out_dir, "outputs.safetensors"))[0]
    dec = bundled.decode_images(images, theirs)
    for key, got in dec.items():
        np.testing.assert_array_equal(got[0], maps[key].numpy(), err_msg=key)
    # The files are not S x S: the model's own transform of them (--resize model) differs.
    whole = np.concatenate([nemo_cpp.load_image(p, None)[None] for p in paths[:1]], axis=1)
    assert relative_l2(bundled.decode_images(whole, theirs)["pts3d"][0, 0], maps["pts3d"][0].numpy()) > 1e-3
