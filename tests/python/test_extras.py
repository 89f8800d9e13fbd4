"""Beyond the official surface: detection (against the nemo command's detections.json) and
the stream API (against decode_images)."""
import json
import os
import subprocess

import numpy as np

from conftest import BUNDLED, DEMO, ROOT


def demo_nemo(bundled, nemo_cpp, seed):
    paths = [os.path.join(DEMO, "templates", f"template_{i}.png") for i in range(4)]
    return bundled.encode_images(nemo_cpp.load_images(paths, bundled.image_size)[None],
                                 300, seed=seed)


def test_detect_matches_cli(bundled, nemo_cpp, tmp_path):
    nemo = demo_nemo(bundled, nemo_cpp, 0)
    path = str(tmp_path / "obj.nemo")
    nemo_cpp.save_nemo(nemo, path)
    scene = os.path.join(DEMO, "scene.png")
    with open(os.path.join(DEMO, "scene.json")) as f:
        fx, fy, cx, cy = json.load(f)["intrinsics"]
    cli = os.environ.get("NEMO_CLI", os.path.join(ROOT, "build", "nemo"))
    subprocess.run([cli, "detect", "--weights", BUNDLED, "--nemo", path, "--image", scene,
                    "--window-divisors", "1", "--intrinsics", f"{fx},{fy},{cx},{cy}",
                    "--out-dir", str(tmp_path / "det")], check=True, capture_output=True)
    with open(tmp_path / "det" / "detections.json") as f:
        want = json.load(f)["instances"]
    image = nemo_cpp.load_image(scene, None)  # its own size
    det = bundled.detect(nemo, image, window_divisors=[1])
    assert len(det) == len(want) >= 1
    maps = det.maps
    assert set(maps) == {"amodal_conf", "modal_conf", "amodal_mask", "modal_mask"}
    assert maps["amodal_mask"].shape == image.shape[2:]
    for got, ref in zip(det.instances, want):
        assert [got["box"][k] for k in ("x0", "y0", "x1", "y1")] == ref["box"]
        assert got["area"] == ref["area"] == int(got["amodal"].sum())
        assert abs(got["score"] - ref["score"]) <= 1e-6
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    poses = bundled.detection_poses(nemo, image, det, K)
    assert [p.ok for p in poses] == [r["pose"]["ok"] for r in want]
    assert [p.reason for p in poses] == [r["pose"].get("reason", "") for r in want]


def test_stream_matches_decode_images(bundled, nemo_cpp):
    a, b = demo_nemo(bundled, nemo_cpp, 1), demo_nemo(bundled, nemo_cpp, 2)
    stream = nemo_cpp.Stream(bundled, [a, b])
    crop = nemo_cpp.load_image(os.path.join(DEMO, "scene.png"), None)  # [1, 3, H, W]
    rows = stream.decode(crop)  # one crop against both NeMOs
    assert rows["pts3d"].shape[0] == 2
    for k, nemo in enumerate([a, b]):
        want = bundled.decode_images(crop[None], nemo["features_3d_updated"])
        for key, value in want.items():
            np.testing.assert_allclose(rows[key][k], value[0, 0], rtol=0, atol=1e-5, err_msg=key)
    only_b = stream.decode_with(1, np.concatenate([crop, crop]))
    np.testing.assert_allclose(only_b["mask"], rows["mask"][[1, 1]], rtol=0, atol=1e-5)


def test_transform_and_concat(golden_models):
    model = golden_models["postnorm_posenc"]
    images = np.random.default_rng(3).random((1, 3, 3, 40, 40), dtype=np.float32)
    a = model.encode_images(images, 60, seed=1)
    b = model.encode_images(images, 40, seed=2)
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
    t = np.array([0.1, -0.2, 0.05], np.float32)
    moved = model.transform(a, R, t, scale=0.5)
    np.testing.assert_allclose(moved["surface_points"][0], 0.5 * a["surface_points"][0] @ R.T + t, atol=1e-6)
    np.testing.assert_allclose(moved["gradients"][0], a["gradients"][0] @ R.T, atol=1e-6)
    np.testing.assert_allclose(moved["distances"], 0.5 * a["distances"], atol=1e-7)
    np.testing.assert_array_equal(moved["features_3d"], a["features_3d"])
    np.testing.assert_allclose(moved["features_3d_updated"],
                               a["features_3d"] + model.point_encoder(moved["surface_points"]), atol=1e-5)
    both = model.concat([a, b])
    assert both["num_templates"] == 6
    for key in ["surface_points", "features_3d", "features_3d_updated", "distances"]:
        np.testing.assert_array_equal(both[key], np.concatenate([a[key], b[key]], axis=1))
