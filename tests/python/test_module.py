"""nemo_cpp against the PyTorch reference (the golden tensors of tests/golden, made by
tests/reference/make_golden.py), the official nemolib.model.Model signatures, the nemo
command, bad inputs and threads."""
import glob
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import (BUNDLED, DEMO, GOLDEN_MODELS, ROOT, channels_first, load_golden,
                      relative_l2)

# The end-to-end bounds of tests/golden/test_golden_model.cpp: float32 rounding (measured
# there at most 2.1e-6), and 1e-4 for features_3d_updated of the engine's own encode, which
# the positional encoding amplifies from surface_points' rounding (measured 1.7e-5).
BOUND = 1e-5
AMPLIFIED_BOUND = 1e-4

# The official dicts' keys (nemolib/model.py: NeMO.forward, DenseXYZPredictor.forward).
OFFICIAL_NEMO_KEYS = {"distances", "gradients", "surface_points", "sample_points", "features_3d"}
OFFICIAL_MAP_KEYS = {"pts3d", "conf", "depth_scaled", "depth_scaled_conf", "mask", "mask_full"}


def golden_case(model):
    inputs = load_golden(model, "inputs.safetensors")
    return inputs, load_golden(model, "encoder.safetensors"), load_golden(model, "decoder.safetensors")


@pytest.mark.parametrize("name", GOLDEN_MODELS)
def test_encode_images_matches_reference(golden_models, name):
    model = golden_models[name]
    inputs, enc, _ = golden_case(name)
    images = channels_first(inputs["template_images"])
    out = model.encode_images(images, inputs["sample_points"][None])
    n, d = enc["features_3d"].shape
    assert OFFICIAL_NEMO_KEYS | {"features_3d_updated"} <= set(out)
    shapes = {"distances": (1, n, 1), "gradients": (1, n, 3), "surface_points": (1, n, 3),
              "sample_points": (1, n, 3), "features_3d": (1, n, d), "features_3d_updated": (1, n, d)}
    for key, shape in shapes.items():
        assert out[key].shape == shape and out[key].dtype == np.float32, key
    np.testing.assert_array_equal(out["sample_points"][0], inputs["sample_points"])
    for key in ["features_3d", "distances", "gradients", "surface_points"]:
        assert relative_l2(out[key][0], enc[key]) <= BOUND, key
    assert relative_l2(out["features_3d_updated"][0], enc["features_3d_updated"]) <= AMPLIFIED_BOUND
    assert out["model_fingerprint"] == model.identity
    assert out["num_templates"] == images.shape[1] and out["image_size"] == model.image_size


@pytest.mark.parametrize("name", GOLDEN_MODELS)
def test_point_encoder_matches_reference(golden_models, name):
    model = golden_models[name]
    inputs, enc, _ = golden_case(name)
    got = model.point_encoder(inputs["sample_points"][None])
    assert got.shape == (1,) + enc["point_encoder.output"].shape
    assert relative_l2(got[0], enc["point_encoder.output"]) <= BOUND
    # The official example's update, from the reference's surface points.
    updated = enc["features_3d"] + model.point_encoder(enc["surface_points"])
    assert relative_l2(updated, enc["features_3d_updated"]) <= BOUND


@pytest.mark.parametrize("name", GOLDEN_MODELS)
def test_decode_images_matches_reference(golden_models, name):
    model = golden_models[name]
    inputs, enc, dec = golden_case(name)
    queries = channels_first(inputs["query_images"])  # [1, 2, 3, H, W]
    out = model.decode_images(queries, enc["features_3d_updated"][None])
    assert set(out) == OFFICIAL_MAP_KEYS
    S = model.image_size
    for key in OFFICIAL_MAP_KEYS:
        want = dec[key]
        assert out[key].shape == (1,) + want.shape, key
        assert out[key].shape[:4] == (1, 2, S, S), key
        assert relative_l2(out[key][0], want) <= BOUND, key
    # Batch rows decode against their own NeMO: row 1 with a NeMO of zeros differs, row 0 not.
    two = model.decode_images(np.concatenate([queries, queries]),
                              np.stack([enc["features_3d_updated"], 0 * enc["features_3d_updated"]]))
    np.testing.assert_allclose(two["pts3d"][0], out["pts3d"][0], rtol=0, atol=1e-6)
    assert not np.allclose(two["pts3d"][1], out["pts3d"][0])


def test_forward_dispatches_as_official(golden_models):
    model = golden_models["postnorm_posenc"]
    inputs, enc, dec = golden_case("postnorm_posenc")
    nemo = model.forward("nemo", channels_first(inputs["template_images"]), inputs["sample_points"][None])
    assert relative_l2(nemo["distances"][0], enc["distances"]) <= BOUND
    out = model.forward("xyz", channels_first(inputs["query_images"]), enc["features_3d_updated"][None])
    assert relative_l2(out["conf"][0], dec["conf"]) <= BOUND
    with pytest.raises(AttributeError, match="Unknown run type"):
        model.forward("segment")


def test_threads_and_precision(golden_models, nemo_cpp):
    path = os.path.join(ROOT, "tests", "golden", "prenorm_bnout", "model.safetensors")
    inputs, enc, dec = golden_case("prenorm_bnout")
    queries = channels_first(inputs["query_images"])
    f = enc["features_3d_updated"][None]
    one = nemo_cpp.Model.from_checkpoint(path, threads=1)
    assert one.precision == "f32" and one.path == path
    np.testing.assert_allclose(one.decode_images(queries, f)["pts3d"],
                               golden_models["prenorm_bnout"].decode_images(queries, f)["pts3d"],
                               rtol=0, atol=1e-6)
    for precision in ("bf16", "int8"):
        low = nemo_cpp.Model.from_checkpoint(path, precision=precision)
        assert low.precision == precision
        out = low.decode_images(queries, f)
        assert out["mask"].shape == (1,) + dec["mask"].shape and np.isfinite(out["mask"]).all()
        # The reference's f32 pointmap within the int8 bound (measured 1.0e-2 bf16,
        # 1.6e-2 int8 on this random-weight model).
        assert relative_l2(out["pts3d"][0], dec["pts3d"]) <= 5e-2
    with pytest.raises(ValueError, match="threads"):
        nemo_cpp.Model.from_checkpoint(path, threads=0)
    with pytest.raises(ValueError, match="CPU"):
        nemo_cpp.Model.from_checkpoint(path, device="cuda")


def test_torch_tensors_are_taken(golden_models):
    torch = pytest.importorskip("torch")
    model = golden_models["prenorm_bnout"]
    inputs, enc, dec = golden_case("prenorm_bnout")
    images = torch.from_numpy(channels_first(inputs["query_images"]))
    features = torch.from_numpy(enc["features_3d_updated"][None]).requires_grad_(True)
    out = model.decode_images(images, features)
    assert relative_l2(out["mask"][0], dec["mask"]) <= BOUND
    # float64 is converted, as the official .float().
    out64 = model.decode_images(images.double(), features.double())
    np.testing.assert_allclose(out64["mask"], out["mask"], rtol=0, atol=1e-6)


def test_module_never_imports_torch(nemo_cpp):
    code = ("import sys, numpy as np, nemo_cpp\n"
            f"m = nemo_cpp.Model.from_checkpoint({os.path.join(ROOT, 'tests/golden/prenorm_bnout/model.safetensors')!r})\n"
            "n = m.encode_images(np.random.rand(1, 2, 3, 30, 30).astype(np.float32), 20, seed=1)\n"
            "m.decode_images(np.random.rand(1, 1, 3, 30, 30).astype(np.float32), n['features_3d_updated'])\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    package_dir = os.path.dirname(os.path.dirname(nemo_cpp.__file__))
    subprocess.run([sys.executable, "-c", code], check=True,
                   env=dict(os.environ, PYTHONPATH=package_dir))


def test_random_sample_points_are_seedable(golden_models):
    model = golden_models["prenorm_bnout"]
    images = channels_first(golden_case("prenorm_bnout")[0]["template_images"])
    a = model.encode_images(images, 50, seed=7)
    b = model.encode_images(images, 50, seed=7)
    c = model.encode_images(images, 50)
    assert a["sample_points"].shape == (1, 50, 3)
    assert np.abs(a["sample_points"]).max() <= 1
    np.testing.assert_array_equal(a["surface_points"], b["surface_points"])
    assert not np.array_equal(a["sample_points"], c["sample_points"])


def test_nemo_files_round_trip(golden_models, tmp_path, nemo_cpp):
    model = golden_models["postnorm_posenc"]
    inputs, _, _ = golden_case("postnorm_posenc")
    nemo = model.encode_images(channels_first(inputs["template_images"]), inputs["sample_points"][None])
    nemo["scale_factor"] = None  # what the official example sets before save_nemo
    path = str(tmp_path / "obj.nemo")
    nemo_cpp.save_nemo(nemo, path)
    back = nemo_cpp.load_nemo(path)
    assert back["scale_factor"] is None
    for key in OFFICIAL_NEMO_KEYS | {"features_3d_updated"}:
        np.testing.assert_array_equal(back[key], nemo[key], err_msg=key)
    for key in ["model_fingerprint", "num_templates", "image_size"]:
        assert back[key] == nemo[key]
    # A loaded NeMO decodes as its arrays do; the dict form checks the model.
    queries = channels_first(inputs["query_images"])
    np.testing.assert_array_equal(model.decode_images(queries, back)["conf"],
                                  model.decode_images(queries, back["features_3d_updated"])["conf"])
    with pytest.raises(ValueError, match="encoded with other weights"):
        golden_models["prenorm_bnout"].decode_images(queries, back)
    with pytest.raises(ValueError, match=r"`gradients` must be \[150, 3\]"):
        nemo_cpp.save_nemo(dict(back, gradients=back["gradients"][:, :5]), path)


def test_cli_and_module_agree(bundled, nemo_cpp, tmp_path):
    """The nemo command's NeMO of the demo templates is the module's, from the same files."""
    cli = os.environ.get("NEMO_CLI", os.path.join(ROOT, "build", "nemo"))
    templates = sorted(glob.glob(os.path.join(DEMO, "templates", "template_[0-3].png")))
    path = str(tmp_path / "cli.nemo")
    subprocess.run([cli, "encode", "--weights", BUNDLED, "--num-points", "300", "--seed", "3",
                    "--out", path] + templates, check=True, capture_output=True)
    images = nemo_cpp.load_images(templates, bundled.image_size)[None]
    assert images.shape[:3] == (1, 4, 3) and images.dtype == np.float32
    ours = bundled.encode_images(images, 300, seed=3)
    theirs = nemo_cpp.load_nemo(path)
    for key in OFFICIAL_NEMO_KEYS | {"features_3d_updated"}:
        assert relative_l2(ours[key], theirs[key]) <= 1e-6, key


def synthetic_maps(S, T, K, box, outliers=0):
    """pts3d of a smooth surface seen through crop `box` of camera K at pose T (the
    geometry of nemolib's _pnp_pose_estimation run backwards), conf 1.5."""
    s = S / (box[2] - box[0])
    v, u = np.indices((S, S)).astype(np.float64)
    x = (u + box[0] * s - K[0, 2] * s) / (K[0, 0] * s)
    y = (v + box[1] * s - K[1, 2] * s) / (K[1, 1] * s)
    z = 2.0 + 0.2 * np.sin(3 * x) * np.cos(2 * y)
    cam = np.stack([x * z, y * z, z], -1).reshape(-1, 3)
    obj = (cam - T[:3, 3]) @ T[:3, :3]  # R^T (X - t)
    pts = obj.reshape(S, S, 3).astype(np.float32)
    rng = np.random.default_rng(0)
    idx = rng.choice(S * S, outliers, replace=False)
    pts.reshape(-1, 3)[idx] += rng.normal(0, 0.5, (outliers, 3)).astype(np.float32)
    return pts, np.full((S, S), 1.5, np.float32)


def test_pnp_pose_estimation(bundled):
    S = bundled.image_size
    angle = 0.4
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    T[:3, 3] = [0.1, -0.05, 0.3]
    K = np.array([[150.0, 0, 80], [0, 150, 80], [0, 0, 1]])
    boxes = np.array([[60, 70, 124, 134], [40, 40, 104, 104]], np.float32)
    maps = [synthetic_maps(S, T, K, b, outliers=40) for b in boxes]
    out = {"pts3d": np.stack([m[0] for m in maps])[None], "conf": np.stack([m[1] for m in maps])[None]}
    out["conf"][0, 1, :, :] = 1.0  # the second crop: nothing confident
    intrinsics = np.repeat(K[None, None], 2, axis=1)  # [b, t, 3, 3], as the official example
    poses = bundled.forward("pnp_pose_estimation", out, boxes[:, None, :], intrinsics,
                            conf_threshold=1.2, reprojectionError=2.0, iterationsCount=500)
    assert isinstance(poses, list) and len(poses) == 2
    assert poses[0].shape == (4, 4) and poses[1] is None
    np.testing.assert_allclose(poses[0], T, atol=1e-4)
    # The official example's argument types: int64 torch boxes [t, 1, 4], int64 intrinsics.
    torch = pytest.importorskip("torch")
    again = bundled.forward("pnp_pose_estimation", out, torch.tensor(boxes.astype(np.int64))[:, None, :],
                            intrinsics.astype(np.int64), conf_threshold=1.2, reprojectionError=2.0,
                            iterationsCount=500)
    np.testing.assert_array_equal(again[0], poses[0])
    details = bundled.estimate_poses(out, boxes, K, conf_threshold=1.2, reprojectionError=2.0)
    assert details[0].ok and details[0].inlier_ratio > 0.9
    assert not details[1].ok and "too few confident points" in details[1].reason
    # The official code's own call (cv2, SQPnP RANSAC) on the same correspondences.
    cv2 = pytest.importorskip("cv2")
    s = S / (boxes[0, 2] - boxes[0, 0])
    v, u = np.indices((S, S))
    pts2d = np.stack([u + boxes[0, 0] * s, v + boxes[0, 1] * s], -1).reshape(-1, 2).astype(np.float32)
    Ks = K * s
    Ks[2, 2] = 1
    ok, rvec, tvec, _ = cv2.solvePnPRansac(out["pts3d"][0, 0].reshape(-1, 3), pts2d, Ks, None,
                                           flags=cv2.SOLVEPNP_SQPNP, iterationsCount=500,
                                           reprojectionError=2.0, confidence=0.99999)
    assert ok
    np.testing.assert_allclose(poses[0][:3, :3], cv2.Rodrigues(rvec)[0], atol=1e-4)
    np.testing.assert_allclose(poses[0][:3, 3], tvec.ravel(), atol=1e-4)


# --- bad inputs: exceptions with the engine's message, never a crash ---------------------

def test_bad_inputs_raise(golden_models, nemo_cpp, tmp_path):
    model = golden_models["prenorm_bnout"]
    inputs, enc, _ = golden_case("prenorm_bnout")
    images = channels_first(inputs["query_images"])
    f = enc["features_3d_updated"][None]
    with pytest.raises(ValueError, match=r"must have shape \[b, t, C, H, W\]"):
        model.decode_images(images[0], f)
    with pytest.raises(ValueError, match="3 \\(RGB\\) channels"):
        model.decode_images(images[:, :, :2], f)
    with pytest.raises(ValueError, match="dtype uint8 is not a floating-point type"):
        model.decode_images((images * 255).astype(np.uint8), f)
    nan = images.copy()
    nan[0, 1, 2, 20, 14] = np.nan  # inside the centre crop
    with pytest.raises(ValueError, match="non-finite"):
        model.decode_images(nan, f)
    with pytest.raises(ValueError, match="non-finite"):
        model.encode_images(nan, 10)
    f_nan = f.copy()
    f_nan[0, 3, 4] = np.nan
    with pytest.raises(ValueError, match="features_3d_updated has a non-finite value"):
        model.decode_images(images, f_nan)
    with pytest.raises(ValueError, match="sample_points has a non-finite value"):
        model.encode_images(images, np.full((1, 5, 3), np.nan, np.float32))
    S = model.image_size
    maps = {"pts3d": np.full((1, 1, S, S, 3), np.nan, np.float32), "conf": np.ones((1, 1, S, S), np.float32)}
    assert "non-finite values in the decoded maps" in model.estimate_poses(maps, [0, 0, 9, 9], np.eye(3))[0].reason
    with pytest.raises(ValueError, match="box.x1 is not finite"):
        model.estimate_poses(maps, [0, 0, np.nan, 9], np.eye(3))
    with pytest.raises(ValueError, match="K.fx is not finite"):
        model.estimate_poses(maps, [0, 0, 9, 9], np.diag([np.nan, 1, 1]))
    with pytest.raises(ValueError, match=r"features_3d_updated must be \[n, 32\]"):
        model.decode_images(images, f[..., :-1])
    with pytest.raises(ValueError, match="batch size"):
        model.decode_images(images, np.concatenate([f, f]))
    with pytest.raises(ValueError, match=r"\[b, n, 3\]"):
        model.encode_images(images, np.zeros((1, 10, 2), np.float32))
    with pytest.raises(ValueError, match="positive count"):
        model.encode_images(images, 0)
    with pytest.raises(ValueError, match="points"):
        model.point_encoder(np.zeros((5, 4), np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        model.point_encoder(np.full((5, 3), np.inf, np.float32))
    with pytest.raises(ValueError, match='precision must be "f32", "bf16" or "int8", got "f16"'):
        nemo_cpp.Model.from_checkpoint(BUNDLED, precision="f16")
    with pytest.raises(OSError, match="no_such.safetensors"):
        nemo_cpp.Model.from_checkpoint(str(tmp_path / "no_such.safetensors"))
    bad = tmp_path / "bad.nemo"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all")
    with pytest.raises(OSError, match="bad.nemo"):
        nemo_cpp.load_nemo(str(bad))
    with pytest.raises(ValueError, match="features_3d_updated"):
        nemo_cpp.save_nemo({"features_3d": f}, str(tmp_path / "x.nemo"))
    with pytest.raises(ValueError, match="not square"):
        S = model.image_size
        maps = {"pts3d": np.zeros((1, 1, S, S, 3), np.float32), "conf": np.zeros((1, 1, S, S), np.float32)}
        model.estimate_poses(maps, [0, 0, 10, 20], np.eye(3))
    assert not (tmp_path / "x.nemo").exists()


def test_non_contiguous_inputs_are_converted(golden_models):
    model = golden_models["prenorm_bnout"]
    inputs, enc, _ = golden_case("prenorm_bnout")
    images = channels_first(inputs["query_images"])
    f = enc["features_3d_updated"][None]
    strided = np.asfortranarray(images)
    assert not strided.flags.c_contiguous
    padded = np.zeros(f.shape[:2] + (2 * f.shape[2],), np.float32)
    padded[..., ::2] = f
    np.testing.assert_array_equal(model.decode_images(strided, padded[..., ::2])["pts3d"],
                                  model.decode_images(images, f)["pts3d"])


# --- threads ------------------------------------------------------------------------------

def run_at_once(calls):
    """Runs the calls in threads at once while this thread takes timestamps (each needs the
    GIL); returns their results, their (start, end) times and the timestamps."""
    results, spans, stamps = {}, {}, []

    def run(i):
        t0 = time.perf_counter()
        results[i] = calls[i]()
        spans[i] = (t0, time.perf_counter())

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(calls))]
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        time.sleep(0.001)
        stamps.append(time.perf_counter())
    for t in threads:
        t.join()
    return results, spans, stamps


def gil_was_free(span, stamps):
    """Timestamps in the middle half of a call: with the GIL held for it there would be none."""
    t0, t1 = span
    q = (t1 - t0) / 4
    return sum(t0 + q < s < t1 - q for s in stamps)


def test_two_threads_at_once(bundled, golden_models):
    """Two threads decode at once (one model shared, and two models) with the results of
    serial calls, and the GIL is free meanwhile: the main thread runs Python in the middle
    half of each call. An encode releases it too."""
    rng = np.random.default_rng(1)
    images = rng.random((1, 6, 3, 64, 64), dtype=np.float32)
    nemo = bundled.encode_images(images[:, :3], 200, seed=0)
    other = golden_models["postnorm_posenc"]
    other_images = rng.random((1, 3, 3, 40, 40), dtype=np.float32)
    other_nemo = other.encode_images(other_images, 100, seed=0)
    jobs = [(bundled, images, nemo), (bundled, images[:, ::-1].copy(), nemo),
            (other, other_images, other_nemo)]
    serial = [m.decode_images(x, n["features_3d_updated"])["pts3d"] for m, x, n in jobs]
    for pair in [(0, 1), (0, 2)]:
        calls = [lambda m=jobs[i][0], x=jobs[i][1], n=jobs[i][2]:
                 m.decode_images(x, n["features_3d_updated"])["pts3d"] for i in pair]
        results, spans, stamps = run_at_once(calls)
        for k, i in enumerate(pair):
            np.testing.assert_array_equal(results[k], serial[i])
        # the long decode of the bundled model
        assert gil_was_free(spans[0], stamps) > 0, "the main thread did not run during a decode"
    results, spans, stamps = run_at_once([lambda: bundled.encode_images(images[:, :3], 200, seed=0)])
    np.testing.assert_array_equal(results[0]["surface_points"], nemo["surface_points"])
    assert gil_was_free(spans[0], stamps) > 0, "the main thread did not run during an encode"


def test_load_nemo_reads_official_nemo_pt(golden_models, nemo_cpp, tmp_path):
    """An official NeMO.pt (torch.save of the official dict, as examples/run_encoder.py
    writes it) through the safe unpickler: the same arrays, no torch imported, and a file
    that names code to run is refused without running it."""
    torch = pytest.importorskip("torch")
    model = golden_models["postnorm_posenc"]
    inputs, _, _ = golden_case("postnorm_posenc")
    nemo = model.encode_images(channels_first(inputs["template_images"]), inputs["sample_points"][None])
    official = {k: torch.from_numpy(nemo[k]) for k in OFFICIAL_NEMO_KEYS | {"features_3d_updated"}}
    official["scale_factor"] = None
    pt = str(tmp_path / "NeMO.pt")
    torch.save(official, pt)
    code = (f"import sys, nemo_cpp\nn = nemo_cpp.load_nemo({pt!r})\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n"
            "print(sorted(n), n['features_3d_updated'].shape, n['scale_factor'])\n")
    package_dir = os.path.dirname(os.path.dirname(nemo_cpp.__file__))
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=package_dir)).stdout
    assert f"{tuple(nemo['features_3d_updated'].shape)} None" in out
    back = nemo_cpp.load_nemo(pt)
    for key in OFFICIAL_NEMO_KEYS | {"features_3d_updated"}:
        np.testing.assert_array_equal(back[key], nemo[key], err_msg=key)
    queries = channels_first(inputs["query_images"])
    np.testing.assert_array_equal(model.decode_images(queries, back["features_3d_updated"])["mask"],
                                  model.decode_images(queries, nemo["features_3d_updated"])["mask"])

    # NeMO.pt -> dict -> .nemo: the file records the model, which a NeMO.pt does not.
    out = tmp_path / "from_pt.nemo"
    with pytest.raises(ValueError, match="no model_fingerprint, num_templates, image_size"):
        nemo_cpp.save_nemo(back, str(out))
    with pytest.raises(ValueError, match="pass its features_3d_updated array to decode_images"):
        model.decode_images(queries, back)
    with pytest.raises(ValueError, match="num_templates is 0"):
        nemo_cpp.save_nemo(dict(back, model_fingerprint=model.identity, image_size=model.image_size,
                                num_templates=0), str(out))
    assert not out.exists()
    back.update(model_fingerprint=model.identity, image_size=model.image_size,
                num_templates=len(inputs["template_images"]))
    nemo_cpp.save_nemo(back, str(out))
    again = nemo_cpp.load_nemo(str(out))
    for key in OFFICIAL_NEMO_KEYS | {"features_3d_updated"}:
        np.testing.assert_array_equal(again[key], nemo[key], err_msg=key)
    for key in ["model_fingerprint", "num_templates", "image_size"]:
        assert again[key] == nemo[key], key
    np.testing.assert_array_equal(model.decode_images(queries, again)["mask"],  # model checked
                                  model.decode_images(queries, nemo["features_3d_updated"])["mask"])

    sentinel = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {sentinel}",))

    evil = str(tmp_path / "evil.pt")
    torch.save(dict(official, scale_factor=Evil()), evil)
    with pytest.raises(OSError, match="evil.pt"):
        nemo_cpp.load_nemo(evil)
    assert not sentinel.exists()
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a pytorch file at all")
    with pytest.raises(OSError, match="junk.pt"):
        nemo_cpp.load_nemo(str(junk))
