"""examples/python/ run on the bundled model and the demo images; their results are the
module's own calls'. An official-style script runs with its imports changed and gives the
PyTorch reference's numbers."""
import glob
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import BUNDLED, DEMO, ROOT, relative_l2

EXAMPLES = os.path.join(ROOT, "examples", "python")


def run_example(nemo_cpp, name, *args):
    package_dir = os.path.dirname(os.path.dirname(nemo_cpp.__file__))
    done = subprocess.run([sys.executable, os.path.join(EXAMPLES, name), *args], check=True,
                          capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=package_dir))
    return done.stdout


def test_examples(nemo_cpp, bundled, tmp_path):
    templates = os.path.join(DEMO, "templates", "template_[0-3].png")
    a, b = str(tmp_path / "a.nemo"), str(tmp_path / "b.nemo")
    out = run_example(nemo_cpp, "encode_from_images.py", "--image-glob", templates,
                      "--num-points", "400", "--seed", "5", "--out", a)
    assert "Saved a NeMO of 400 points" in out
    run_example(nemo_cpp, "encode_from_images.py", "--image-glob", templates,
                "--num-points", "400", "--seed", "6", "--out", b)
    paths = [os.path.join(DEMO, "templates", f"template_{i}.png") for i in range(4)]
    images = nemo_cpp.load_images(paths, bundled.image_size)[None]
    nemo = bundled.encode_images(images, 400, seed=5)
    saved = nemo_cpp.load_nemo(a)
    for key in ["surface_points", "features_3d", "features_3d_updated"]:
        assert relative_l2(saved[key], nemo[key]) <= 1e-6, key

    scene = os.path.join(DEMO, "scene.png")
    npz = str(tmp_path / "out.npz")
    out = run_example(nemo_cpp, "decode_image.py", "--nemo-path", a, "--image-path", scene, "--out", npz)
    assert "- pts3d [1, 1, 64, 64, 3]" in out
    want = bundled.decode_images(nemo_cpp.load_image(scene, bundled.image_size)[None], saved["features_3d_updated"])
    with np.load(npz) as got:
        assert set(got.files) == set(want)
        for key in want:
            assert relative_l2(got[key], want[key]) <= 1e-6, key

    with open(os.path.join(DEMO, "scene.json")) as f:
        info = json.load(f)
    out = run_example(nemo_cpp, "pnp_on_frames.py", "--nemo-path", a, "--frames", scene,
                      "--intrinsics", ",".join(map(str, info["intrinsics"])),
                      "--box", ",".join(map(str, info["box"])))
    # The bundled model's confidence did not learn (README): no pose, and the reason says so.
    assert out.startswith("frame 0: no pose (too few confident points"), out

    out = run_example(nemo_cpp, "several_nemos.py", "--nemo-paths", a, b, "--image-path", scene)
    lines = out.splitlines()
    assert len(lines) == 2 and lines[0].startswith("a.nemo: mask") and lines[1].startswith("b.nemo: mask")


def test_official_style_script(nemo_cpp, tmp_path):
    """An official-style script (official_style.py: the official examples' calls, torch
    included) runs with `nemolib` replaced by `nemo_cpp` in its imports, and gives the
    PyTorch reference's numbers for the official loaders' pixels (Pillow open, resize to
    224, the model's transform to its S)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("cv2")
    Image = pytest.importorskip("PIL.Image")
    with open(os.path.join(ROOT, "tests", "python", "official_style.py")) as f:
        text = f.read()
    assert text.count("from nemolib.") == 2
    script = tmp_path / "script.py"
    script.write_text(text.replace("from nemolib.", "from nemo_cpp."))
    scene = os.path.join(DEMO, "scene.png")
    templates = sorted(glob.glob(os.path.join(DEMO, "templates", "template_[0-3].png")))
    out = run_example(nemo_cpp, str(script), "--checkpoint", BUNDLED, "--num-points", "300",
                      "--image-glob", os.path.join(DEMO, "templates", "template_[0-3].png"),
                      "--image-path", scene, "--frame-path", scene, "--out-dir", str(tmp_path))
    # The bundled model's confidence did not learn: the official PnP path says so as the
    # official does, and finds no pose.
    assert out == "Not enough valid points for image 0, skipping PnP\nCamera Poses 0 of 1\n", out

    sys.path.insert(0, os.path.join(ROOT, "tests", "reference"))
    import make_golden

    torch.set_num_threads(2)
    ref = make_golden.model_from_file(BUNDLED)

    def official(path):  # nemolib.utils.load_image: PIL, Resize((224, 224), BICUBIC), ToTensor
        with Image.open(path) as im:
            pixels = np.asarray(im.convert("RGB").resize((224, 224), Image.Resampling.BICUBIC))
        return torch.from_numpy(pixels.astype(np.float32) / np.float32(255))

    saved = nemo_cpp.load_nemo(str(tmp_path / "NeMO.pt"))
    want = ref.encode(torch.stack([official(p) for p in templates]),
                      torch.from_numpy(saved["sample_points"][0]))
    errors = {k: relative_l2(saved[k][0], want[k].numpy())
              for k in ["surface_points", "features_3d", "distances", "gradients", "features_3d_updated"]}
    dec = ref.decode(official(scene)[None], want["features_3d_updated"])  # scene is square: frame = file
    for name in ["image", "frame"]:
        with np.load(tmp_path / f"{name}.npz") as got:
            errors.update({f"{name} {k}": relative_l2(got[k][0], dec[k].numpy()) for k in got.files})
    # test_module.py's bound; measured at most 4.5e-6 (pts3d), 8.2e-7 for the NeMO.
    bad = {k: e for k, e in errors.items() if not e <= 1e-5}
    assert not bad, bad
