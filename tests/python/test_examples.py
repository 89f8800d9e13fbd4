"""examples/python/ run on the bundled model and the demo images; their results are the
module's own calls'."""
import json
import os
import subprocess
import sys

import numpy as np

from conftest import DEMO, ROOT, relative_l2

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
