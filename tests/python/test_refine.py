"""nemo_cpp's reconstruction, ICP with depth, alignment and file readers against the nemo
command's outputs on a golden model (the same NeMO file and images), against Pillow and
hand-written files, and their bad inputs."""
import json
import os
import struct
import subprocess

import numpy as np
import pytest
from PIL import Image

from conftest import DEMO, ROOT

CLI = os.environ.get("NEMO_CLI", os.path.join(ROOT, "build", "nemo"))
GOLDEN = "postnorm_posenc"
W = os.path.join(ROOT, "tests", "golden", GOLDEN, "model.safetensors")
SCENE = os.path.join(DEMO, "scene.png")
K = np.array([[156.2, 0, 80], [0, 156.2, 80], [0, 0, 1]])


def cli(*args):
    subprocess.run([CLI, args[0], "--quiet", "--threads", "2", *args[1:]], check=True,
                   capture_output=True)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A NeMO encoded by the nemo command, a depth image and the golden model's maps of the
    demo scene decoded whole (--resize model)."""
    d = tmp_path_factory.mktemp("refine")
    nemo = str(d / "a.nemo")
    templates = [os.path.join(DEMO, "templates", f"template_{i}.png") for i in range(3)]
    cli("encode", "--weights", W, "--num-points", "150", "--seed", "3", "--out", nemo, *templates)
    y, x = np.indices((160, 160))
    raw = (6000 + 3 * x + 2 * y + (x * y) % 7).astype(np.uint16)  # millimetres
    Image.fromarray(raw).save(d / "depth.png")
    cli("decode", "--weights", W, "--nemo", nemo, "--out-dir", str(d / "dec"), "--resize", "model",
        "--no-pictures", SCENE)
    return d, nemo, raw


def test_reconstruct_matches_cli(golden_models, nemo_cpp, work, tmp_path):
    d, nemo, _ = work
    model = golden_models[GOLDEN]
    views = [os.path.join(DEMO, "templates", "template_3.png"), SCENE]
    cli("reconstruct", "--weights", W, "--nemo", nemo, "--out", str(tmp_path / "r.ply"), "--ascii",
        "--intrinsics", "94.7,94.7,29.9,34.0", "--json", str(tmp_path / "r.json"),
        "--conf-threshold", "0", "--min-points", "6", "--min-inlier-ratio", "0", "--resize", "model",
        *views)
    got = model.reconstruct(nemo_cpp.load_nemo(nemo), [nemo_cpp.load_image(v, None) for v in views],
                            intrinsic=[[94.7, 0, 29.9], [0, 94.7, 34.0], [0, 0, 1]],
                            conf_threshold=0, min_points=6, min_inlier_ratio=0)
    with open(tmp_path / "r.ply") as f:
        lines = f.read().splitlines()
    rows = np.array([line.split() for line in lines[lines.index("end_header") + 1:]])
    assert got["points"].dtype == np.float32 and got["colors"].dtype == np.uint8
    # %.9g round-trips float32: the cloud is the command's exactly.
    np.testing.assert_array_equal(got["points"], rows[:, :3].astype(np.float32))
    np.testing.assert_array_equal(got["colors"], rows[:, 3:].astype(np.uint8))
    want = json.load(open(tmp_path / "r.json"))["views"]
    assert [v["points"] for v in got["views"]] == [v["points"] for v in want]
    assert any(v["pose"].ok for v in got["views"])  # PnP ran
    for v, w in zip(got["views"], want):
        assert v["pose"].ok == w["ok"] and v["pose"].valid_points == w["valid_points"]
        if w["ok"]:
            np.testing.assert_array_equal(v["pose"].T, np.array(w["T"]))
    # Without intrinsics: the same cloud, no poses.
    bare = model.reconstruct(nemo_cpp.load_nemo(nemo), [nemo_cpp.load_image(v, None) for v in views],
                             conf_threshold=0)
    np.testing.assert_array_equal(bare["points"], got["points"])
    assert not any(v["pose"].ok for v in bare["views"])


@pytest.mark.parametrize("source", ["pointmap", "nemo"])
def test_refine_pose_matches_cli(golden_models, nemo_cpp, work, tmp_path, source):
    d, nemo, _ = work
    model = golden_models[GOLDEN]
    out = str(tmp_path / "pose.json")
    common = ["--intrinsics", "156.2,156.2,80,80", "--box", "0,0,160,160", "--json", out,
              "--depth", str(d / "depth.png"), "--icp-source", source, "--conf-threshold", "0",
              "--min-points", "6", "--min-inlier-ratio", "0"]
    if source == "pointmap":
        cli("pose", "--outputs", str(d / "dec" / "outputs.safetensors"), *common)
    else:
        cli("pose", "--weights", W, "--nemo", nemo, "--image", SCENE, "--resize", "model", *common)
    want = json.load(open(out))["poses"][0]
    assert want["ok"], want  # a PnP pose to refine
    obj = nemo_cpp.load_nemo(nemo)
    maps = model.decode_images(nemo_cpp.load_image(SCENE, None)[None], obj)
    row = {k: maps[k][0, 0] for k in ("pts3d", "conf", "mask")}
    depth = nemo_cpp.load_depth(str(d / "depth.png"))
    got = model.refine_pose(np.array(want["icp"]["T_before"]), row, [0, 0, 160, 160], K, depth,
                            nemo=obj if source == "nemo" else None, conf_threshold=0)
    icp = want["icp"]
    # The target was built; with the pointmap ICP iterates (the golden model's NeMO points
    # meet no depth: a data outcome, compared all the same).
    assert got["depth_points"] > 0 and (source == "nemo" or got["iterations"] >= 1)
    for key in ("ok", "scale", "inlier_rmse", "inliers", "correspondences", "depth_points",
                "iterations"):
        assert got[key] == icp[key], key
    assert got["reason"] == icp.get("reason", "")
    np.testing.assert_array_equal(got["T"], np.array(want["T"]))


def test_refine_pose_bad_inputs(golden_models, nemo_cpp, work):
    model = golden_models[GOLDEN]
    S = model.image_size
    row = {"pts3d": np.zeros((S, S, 3), np.float32), "conf": np.ones((S, S), np.float32),
           "mask": np.ones((S, S), np.float32)}
    depth = np.ones((160, 160), np.float32)
    T = np.eye(4)
    with pytest.raises(ValueError, match="mask"):
        model.refine_pose(T, {"pts3d": row["pts3d"], "conf": row["conf"]}, [0, 0, 160, 160], K, depth)
    with pytest.raises(ValueError, match=r"\[S, S, 3\]"):
        model.refine_pose(T, dict(row, pts3d=np.zeros((S, S, 2), np.float32)), [0, 0, 160, 160], K, depth)
    with pytest.raises(ValueError, match="depth"):
        model.refine_pose(T, row, [0, 0, 160, 160], K, depth[None])
    with pytest.raises(ValueError, match="box"):
        model.refine_pose(T, row, [0, 0, 160], K, depth)
    with pytest.raises(ValueError, match="not finite"):
        model.refine_pose(T, row, [0, 0, np.nan, 160], K, depth)
    with pytest.raises(ValueError, match="intrinsic"):
        model.refine_pose(T, row, [0, 0, 160, 160], np.eye(4), depth)
    bad_T = T.copy()
    bad_T[0, 3] = np.inf
    with pytest.raises(ValueError, match="pnp.T"):
        model.refine_pose(bad_T, row, [0, 0, 160, 160], K, depth)


def test_align_poses_recovers_a_known_correction(nemo_cpp):
    def rodrigues(r):
        theta = np.linalg.norm(r)
        k = r / theta
        X = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(theta) * X + (1 - np.cos(theta)) * X @ X

    rng = np.random.default_rng(5)
    s, R, t = 40.0, rodrigues(np.array([0.3, -0.2, 0.5])), np.array([0.05, -0.02, 0.1])
    np.testing.assert_allclose(nemo_cpp.axis_angle_to_rotation([0.3, -0.2, 0.5]), R, atol=1e-12)
    est, gt = [], []
    for _ in range(8):
        T = np.eye(4)
        T[:3, :3] = rodrigues(rng.normal(size=3))
        T[:3, 3] = rng.normal(size=3) * 0.2 + [0, 0, 2]
        G = np.eye(4)  # the correction, written out: [R_est R, s (R_est t + t_est)]
        G[:3, :3] = T[:3, :3] @ R
        G[:3, 3] = s * (T[:3, :3] @ t + T[:3, 3])
        est.append(T)
        gt.append(G)
    a = nemo_cpp.align_poses(np.array(est), np.array(gt))
    assert abs(a["scale"] / s - 1) < 1e-3
    np.testing.assert_allclose(a["R"], R, atol=1e-3)
    np.testing.assert_allclose(a["t"], t, atol=1e-3)
    assert len(a["used"]) == 5
    np.testing.assert_allclose(nemo_cpp.apply_alignment(a, est[3]), gt[3], rtol=1e-3, atol=1e-2)
    with pytest.raises(ValueError, match=r"\[n, 4, 4\]"):
        nemo_cpp.align_poses(np.array(est)[:, :3], np.array(gt))
    with pytest.raises(ValueError, match="T_gt"):
        nemo_cpp.align_poses(np.array(est), np.array(gt)[:3])
    with pytest.raises(ValueError, match="k >= 1"):
        nemo_cpp.align_poses(np.array(est), np.array(gt), k=0)
    with pytest.raises(ValueError, match="not finite"):
        nemo_cpp.axis_angle_to_rotation([0, np.nan, 0])


def test_file_readers(nemo_cpp, work, tmp_path):
    d, nemo, raw = work
    np.testing.assert_array_equal(nemo_cpp.load_depth(str(d / "depth.png"), 0.5),
                                  (np.asarray(Image.open(d / "depth.png")) * 0.5).astype(np.float32))
    pts = np.arange(12, dtype=np.float32).reshape(4, 3) / 7
    header = json.dumps({"sample_points": {"dtype": "F32", "shape": [4, 3],
                                           "data_offsets": [0, pts.nbytes]}}).encode()
    path = tmp_path / "points.safetensors"
    path.write_bytes(struct.pack("<Q", len(header)) + header + pts.tobytes())
    np.testing.assert_array_equal(nemo_cpp.load_sample_points(str(path)), pts)
    info = subprocess.run([CLI, "info", "--fingerprint", nemo], check=True, capture_output=True,
                          text=True).stdout
    assert f"fingerprint: {nemo_cpp.file_fingerprint(nemo)}\n" in info
    with pytest.raises(OSError, match="nope.png"):
        nemo_cpp.load_depth(str(tmp_path / "nope.png"))
    with pytest.raises(OSError, match="16-bit"):
        nemo_cpp.load_depth(SCENE)
    with pytest.raises(ValueError, match="scale"):
        nemo_cpp.load_depth(str(d / "depth.png"), 0.0)
    with pytest.raises(OSError, match="sample_points"):
        nemo_cpp.load_sample_points(W)
    with pytest.raises(OSError):
        nemo_cpp.file_fingerprint(SCENE)


def test_pose_box_holds_the_projected_points(nemo_cpp, work):
    """nemo track's next crop from a pose: a square around the NeMO's projected points, with
    the margin; None and a reason where the pose gives none."""
    _, nemo_path, _ = work
    nemo = nemo_cpp.load_nemo(nemo_path)
    pts = nemo["surface_points"].astype(np.float64).reshape(-1, 3)
    T = np.eye(4)
    T[2, 3] = 20.0  # the object (a random model's points, within 5 units) in front of the camera
    box, reason = nemo_cpp.pose_box(nemo, T, K, 160, 160)
    assert reason == "" and box is not None
    cam = pts + T[:3, 3]
    u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
    v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
    assert box["x1"] - box["x0"] == pytest.approx(box["y1"] - box["y0"])  # square
    inside = lambda lo, hi, a: lo <= a.min() and a.max() <= hi
    assert inside(box["x0"], box["x1"], np.clip(u, 0, 160)) and inside(box["y0"], box["y1"], np.clip(v, 0, 160))
    tight, _ = nemo_cpp.pose_box(nemo, T, K, 160, 160, margin=0.0)
    assert tight["x1"] - tight["x0"] < box["x1"] - box["x0"]  # the margin grows it
    T[2, 3] = -20.0
    none, why = nemo_cpp.pose_box(nemo, T, K, 160, 160)
    assert none is None and "behind the camera" in why
    with pytest.raises(ValueError):
        nemo_cpp.pose_box(nemo, T, np.zeros((3, 3)), 160, 160)
