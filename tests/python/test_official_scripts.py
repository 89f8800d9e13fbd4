"""Official-style scripts (written against the official package, in the style of its
examples) run on nemo_cpp with `nemolib` replaced by `nemo_cpp` in their imports and nothing
else: official_style_tour.py takes the official checkpoint layout (.pth), a video, and the
official helpers and pictures. The examples import einops, which Debian does not package:
a stand-in with the one function they use goes on their path."""
import glob
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import DEMO, ROOT, relative_l2
from test_official_model import GOLDEN, lightning_checkpoint

torch = pytest.importorskip("torch")
cv2 = pytest.importorskip("cv2")
pytest.importorskip("matplotlib")
pytest.importorskip("plotly")

# einops.rearrange for the patterns the scripts use: axis names, groups in parentheses on
# either side (a split takes its sizes as keywords or from the shape), and 1.
EINOPS = '''
import math
import re


def _groups(side):
    return [t[1:-1].split() if t.startswith("(") else [t] for t in re.findall(r"\\([^)]*\\)|\\S+", side)]


def rearrange(x, pattern, **sizes):
    left, right = (_groups(s) for s in pattern.split("->"))
    names = []
    for group, n in zip(left, x.shape):
        unknown = [a for a in group if a not in sizes]
        if unknown:
            sizes[unknown[0]] = n // math.prod(sizes[a] for a in group if a in sizes)
        names += group
    x = x.reshape([sizes[a] for a in names])
    order = [names.index(a) for g in right for a in g if a != "1"]
    x = x.permute(order) if hasattr(x, "permute") else x.transpose(order)
    return x.reshape([math.prod(sizes[a] for a in g if a != "1") for g in right])
'''


def run_official_style(nemo_cpp, tmp_path, name, *args):
    with open(os.path.join(ROOT, "tests", "python", name)) as f:
        text = f.read()
    assert text.count("from nemolib.") == 3
    (tmp_path / "script.py").write_text(text.replace("from nemolib.", "from nemo_cpp."))
    (tmp_path / "einops.py").write_text(EINOPS)
    package_dir = os.path.dirname(os.path.dirname(nemo_cpp.__file__))
    done = subprocess.run([sys.executable, str(tmp_path / "script.py"), *map(str, args)],
                          capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=f"{tmp_path}:{package_dir}",
                                   NEMO_CACHE_DIR=str(tmp_path / "cache")))
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_official_style_tour(nemo_cpp, golden_models, tmp_path):
    S = 32  # the golden model's image size
    pth = tmp_path / "checkpoint.pth"
    torch.save(lightning_checkpoint(GOLDEN), pth)
    frames = [cv2.imread(p) for p in sorted(glob.glob(os.path.join(DEMO, "templates", "template_*.png")))[:2]]
    video = str(tmp_path / "video.mp4")
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"mp4v"), 5, (w, h))
    for f in frames:
        writer.write(f)
    writer.release()
    out_dir = tmp_path / "out"
    templates = os.path.join(DEMO, "templates", "template_[0-2].png")
    out = run_official_style(nemo_cpp, tmp_path, "official_style_tour.py", "--checkpoint", pth,
                             "--image-glob", templates, "--video", video, "--out-dir", out_dir,
                             "--size", S, "--num-points", 120, "--seed", 5, "--conf-threshold", 1.0,
                             "--reprojection-error", 1000.0)
    lines = out.splitlines()
    assert lines[0] == "video: 2 frames, 2 poses", out
    assert lines[1] == f"several: mosaic {2 * S}x{5 * S}, 2 poses"
    assert lines[2].startswith("detect: ") and lines[2].endswith(" boxes")
    assert lines[3].startswith("reconstruct: ") and lines[3].endswith(" of 3 cameras, demo 1")
    for name in ["NeMO.png", "NeMO.pt", "video_predictions.mp4", "turn_0.png", "turn_1.png", "reconstruction.html"]:
        assert (out_dir / name).stat().st_size > 0, name

    # The NeMO is the engine's for the same pixels and the points torch.manual_seed(5) draws.
    model = golden_models["postnorm_posenc"]
    torch.manual_seed(5)
    points = (torch.rand(1, 120, 3) * 2 - 1).numpy()
    want = model.encode_images(nemo_cpp.load_images(sorted(glob.glob(templates)), S)[None], points)
    saved = torch.load(out_dir / "NeMO.pt")
    for key in ["sample_points", "surface_points", "features_3d", "features_3d_updated"]:
        assert relative_l2(saved[key].numpy(), want[key]) <= 1e-6, key
    # The last video frame's maps are the engine's for that frame's pixels.
    cap = cv2.VideoCapture(video)
    for _ in range(2):
        last = cap.read()[1]
    pixels = nemo_cpp.image_to_tensor(nemo_cpp.center_crop(cv2.cvtColor(last, cv2.COLOR_BGR2RGB)), S)[None]
    maps = model.decode_images(pixels, saved["features_3d_updated"].numpy())
    with np.load(out_dir / "last_frame.npz") as got:
        for key in maps:
            np.testing.assert_array_equal(got[key], maps[key], err_msg=key)
