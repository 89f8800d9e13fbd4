"""The binding's own behaviour: outputs the library holds reach numpy without a copy (their
base keeps the library's buffer alive), and every argument of a kind is checked alike."""
import gc
import logging
import os

import numpy as np
import pytest
from PIL import Image

from conftest import DEMO, ROOT

GOLDEN = "postnorm_posenc"
K = np.array([[156.25, 0, 80], [0, 156.25, 80], [0, 0, 1]])


@pytest.fixture(scope="module")
def case(golden_models, nemo_cpp):
    model = golden_models[GOLDEN]
    S = model.image_size
    templates = [os.path.join(DEMO, "templates", f"template_{i}.png") for i in range(3)]
    nemo = model.encode_images(nemo_cpp.load_images(templates, S)[None], 120, seed=1)
    queries = nemo_cpp.load_images([os.path.join(DEMO, "scene.png"), templates[2]], S)[None]
    return model, nemo, queries


def is_view(a):
    """An array over someone else's buffer (not a numpy-owned copy)."""
    return a.base is not None and not a.flags.owndata


def churn(model, nemo, queries):
    """Decodes and frees other maps, so a buffer freed too early would be overwritten (the
    library reuses freed blocks)."""
    for _ in range(2):
        model.decode_images(queries[:, ::-1].copy(), nemo)
    gc.collect()


def test_decoded_maps_are_views_that_outlive_their_dict(case):
    model, nemo, queries = case
    out = model.decode_images(queries, nemo)
    assert all(is_view(a) and a.flags.writeable and a.flags.c_contiguous for a in out.values())
    conf, want = out["conf"], out["conf"].copy()
    del out
    churn(model, nemo, queries)
    np.testing.assert_array_equal(conf, want)
    # Several batch rows are stacked into a new array.
    two = model.decode_images(np.concatenate([queries, queries]), nemo["features_3d_updated"].repeat(2, 0))
    assert two["pts3d"].flags.owndata and two["pts3d"].shape[:2] == (2, 2)


def test_nemo_arrays_and_stream_maps_are_views(case, nemo_cpp):
    model, nemo, queries = case
    fresh = model.encode_images(nemo_cpp.load_images([os.path.join(DEMO, "scene.png")],
                                                     model.image_size)[None], 50, seed=2)
    assert all(is_view(fresh[k]) for k in ("surface_points", "features_3d_updated"))
    stream = nemo_cpp.Stream(model, [nemo])
    rows = stream.decode(queries[0, :1])
    want = {k: v.copy() for k, v in rows.items()}
    assert all(is_view(a) for a in rows.values())
    del stream
    churn(model, nemo, queries)
    for k, v in want.items():
        np.testing.assert_array_equal(rows[k], v)


def test_detection_maps_are_read_only_views_of_the_detection(case, nemo_cpp):
    model, nemo, _ = case
    scene = nemo_cpp.load_image(os.path.join(DEMO, "scene.png"), None)[0]
    det = model.detect(nemo, scene, window_divisors=[1], min_area=16)
    maps = det.maps
    assert all(is_view(a) and not a.flags.writeable for a in maps.values())
    want = maps["amodal_conf"].copy()
    with pytest.raises(ValueError, match="read-only"):
        maps["amodal_conf"][0, 0] = 1
    del det
    gc.collect()
    np.testing.assert_array_equal(maps["amodal_conf"], want)


def test_depth_and_points_files_are_not_copied(nemo_cpp, tmp_path):
    raw = (np.arange(6 * 5, dtype=np.uint16).reshape(6, 5) * 100 + 7)
    Image.fromarray(raw).save(tmp_path / "d.png")
    depth = nemo_cpp.load_depth(str(tmp_path / "d.png"), 0.001)
    assert is_view(depth) and depth.flags.writeable and type(depth.base).__name__ == "PyCapsule"
    assert depth.shape == (6, 5) and depth.dtype == np.float32
    np.testing.assert_array_equal(depth, (raw * 0.001).astype(np.float32))


def test_intrinsics_are_checked_alike_everywhere(case, nemo_cpp):
    model, nemo, queries = case
    skewed = K.copy()
    skewed[0, 1] = 0.5
    out = model.decode_images(queries, nemo)
    scene = nemo_cpp.load_image(os.path.join(DEMO, "scene.png"), None)[0]
    det = model.detect(nemo, scene, window_divisors=[1], min_area=16)
    row = {k: v[0, 0] for k, v in out.items()}
    calls = [lambda: model.estimate_poses(out, [0, 0, 160, 160], skewed),
             lambda: model.detection_poses(nemo, scene, det, skewed),
             lambda: model.reconstruct(nemo, [scene], intrinsic=skewed),
             lambda: model.refine_pose(np.eye(4), row, [0, 0, 160, 160], skewed, np.ones((9, 9), np.float32))]
    for call in calls:
        with pytest.raises(ValueError, match=r"intrinsic.*\[\[fx, 0, cx\]"):
            call()


def test_library_messages_go_to_logging(nemo_cpp, monkeypatch, caplog, capfd, tmp_path):
    """The packing cache's notes (a load, the GIL released: the hook takes it) as records of
    the "nemo_cpp" logger, INFO for a packing and WARNING for a cache it cannot write, and
    nothing on stderr."""
    weights = os.path.join(ROOT, "tests", "golden", GOLDEN, "model.safetensors")
    caplog.set_level(logging.INFO, logger="nemo_cpp")
    monkeypatch.setenv("NEMO_CACHE_DIR", str(tmp_path / "cache"))
    nemo_cpp.Model.from_checkpoint(weights)
    (tmp_path / "file").write_text("not a directory")
    monkeypatch.setenv("NEMO_CACHE_DIR", str(tmp_path / "file"))
    nemo_cpp.Model.from_checkpoint(weights)
    records = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "nemo_cpp"]
    assert len(records) == 2, records
    assert records[0][0] == logging.INFO and records[0][1].startswith("packed " + weights)
    assert records[1][0] == logging.WARNING and "cannot cache" in records[1][1]
    assert "nemo-cpp:" not in capfd.readouterr().err


THREADS_SCRIPT = """
import os, sys
import numpy as np
import nemo_cpp
threads = lambda: len(os.listdir("/proc/self/task"))
model = nemo_cpp.Model.from_checkpoint(sys.argv[1], threads=1)
S = model.image_size
rng = np.random.default_rng(0)
nemo = model.encode_images(rng.random((1, 1, 3, S, S), np.float32), 20, seed=0)
stream = nemo_cpp.Stream(model, [nemo])
crop = rng.random((1, 3, S, S), np.float32)
stream.decode(crop)
before = threads()
model.set_threads(2)
stream.decode(crop)
print(before, threads(), model.threads)
"""


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in /proc")
def test_a_stream_follows_set_threads(nemo_cpp, tmp_path):
    """Threads set on the model after its stream was made reach the stream's next decode:
    in a fresh process whose decodes ran on one thread, the engine's pool (OpenMP's,
    started by the first call with more than one) gains its thread then."""
    import subprocess
    import sys

    weights = os.path.join(ROOT, "tests", "golden", GOLDEN, "model.safetensors")
    env = {k: v for k, v in os.environ.items() if not k.startswith("OMP_")}
    env.update(PYTHONPATH=os.path.dirname(os.path.dirname(nemo_cpp.__file__)), NEMO_CACHE_DIR="off")
    out = subprocess.run([sys.executable, "-c", THREADS_SCRIPT, weights], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    before, after, set_ = int(out[0]), int(out[1]), out[2]
    assert set_ == "2" and after == before + 1, out


def test_decode_timings_and_pairs(case, nemo_cpp):
    model, nemo, queries = case
    timings = {}
    out = model.decode_images(queries, nemo, timings=timings)
    assert set(timings) == {"preprocess_ms", "backbone_ms", "tokens_ms", "head_ms"}
    assert all(v > 0 for v in timings.values()), timings
    stream = nemo_cpp.Stream(model, [nemo, nemo])
    # Two crops, two NeMOs: crop k against NeMO k; decode_with: every crop against one NeMO.
    t2 = {}
    rows = stream.decode(queries[0], timings=t2)
    assert rows["conf"].shape[0] == 2 and t2["backbone_ms"] > 0
    np.testing.assert_array_equal(rows["conf"], out["conf"][0])
    np.testing.assert_array_equal(stream.decode_with(1, queries[0])["conf"], out["conf"][0])
    # Three crops and two NeMOs: every crop against every NeMO, row k * 3 + i.
    three = np.concatenate([queries[0], queries[0, :1]])
    np.testing.assert_array_equal(stream.decode(three)["conf"][[0, 1, 3, 4]],
                                  np.concatenate([out["conf"][0]] * 2))
    with pytest.raises(ValueError, match="timings"):
        model.decode_images(queries, nemo, timings=[])
