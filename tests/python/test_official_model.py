"""The official-shaped namespace (nemo_cpp.model, nemo_cpp.utils, nemo_cpp.visualization)
as the official examples use it: every name the official modules export, torch tensors in
and out, the callable Model and its nn.Module habits, NeMO.pt files both ways (torch.load of
ours, ours of torch.save's), the official checkpoint (.pth) and the official PnP call."""
import json
import logging
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from conftest import ROOT, channels_first, load_golden
from test_module import synthetic_maps

torch = pytest.importorskip("torch")
GOLDEN = os.path.join(ROOT, "tests", "golden", "postnorm_posenc", "model.safetensors")

# What DLR-RM/NeMO's src/nemolib modules define at their top level (their own names, not
# the modules they import).
OFFICIAL_NAMES = {
    "model": ["Model", "MaybeToTensor"],
    "utils": ["confidence_to_imgs", "get_3d_bbox", "rodrigues_rotation", "batch_transform_points",
              "masks_to_bounding_boxes", "scale_images", "MaybeToTensor", "image_to_tensor",
              "center_crop", "load_image", "load_images", "to_numpy", "save_nemo", "load_nemo"],
    "visualization": ["device", "todevice", "to_device", "draw_3d_box", "draw_pose_axes", "to_numpy",
                      "cat", "OPENGL", "CAM_COLORS", "get_opencv_camera_frustum", "visualize_nemo",
                      "get_point_cloud_image", "save_point_cloud_html", "get_prediction_image",
                      "get_prediction_image_full", "get_prediction_image_from_decoder_output",
                      "confidence_to_imgs"],
}
MODEL_METHODS = ["from_checkpoint", "encode_images", "decode_images", "forward", "extract_feature",
                 "point_encoder", "eval", "train", "to", "__call__"]


@pytest.fixture(scope="module")
def official(nemo_cpp):
    from nemo_cpp import model, utils, visualization

    return model, utils, visualization


@pytest.fixture(scope="module")
def golden():
    from nemo_cpp.model import Model

    return Model.from_checkpoint(GOLDEN)


def test_every_official_name(official):
    for module in official:
        missing = [n for n in OFFICIAL_NAMES[module.__name__.split(".")[1]] if not hasattr(module, n)]
        assert not missing, (module.__name__, missing)
    model = official[0].Model
    assert all(callable(getattr(model, m)) for m in MODEL_METHODS)


def test_torch_in_and_out(golden, golden_models, official):
    """Tensors in, tensors out, the core's numbers."""
    _, utils, _ = official
    core = golden_models["postnorm_posenc"]
    inputs = load_golden("postnorm_posenc", "inputs.safetensors")
    templates = torch.from_numpy(channels_first(inputs["template_images"]))
    points = torch.from_numpy(inputs["sample_points"][None])
    nemo = golden.encode_images(templates, points)
    want = core.encode_images(templates.numpy(), points.numpy())
    for key in ["distances", "gradients", "surface_points", "sample_points", "features_3d"]:
        assert isinstance(nemo[key], torch.Tensor), key
        np.testing.assert_array_equal(nemo[key].numpy(), want[key], err_msg=key)
    updated = nemo["features_3d"] + golden.point_encoder(nemo["surface_points"])  # as run_encoder.py
    assert isinstance(updated, torch.Tensor)
    np.testing.assert_allclose(updated.numpy(), want["features_3d_updated"], rtol=1e-6, atol=1e-6)

    queries = torch.from_numpy(channels_first(inputs["query_images"]))
    maps = golden.decode_images(queries, updated)
    called = golden("xyz", images=queries, features_3d=updated)  # run_detection_on_video.py
    direct = core.decode_images(queries.numpy(), updated.numpy())
    assert set(maps) == set(direct) == {"pts3d", "conf", "depth_scaled", "depth_scaled_conf", "mask", "mask_full"}
    for key in direct:
        assert isinstance(maps[key], torch.Tensor) and maps[key].dtype == torch.float32
        np.testing.assert_array_equal(maps[key].numpy(), direct[key], err_msg=key)
        np.testing.assert_array_equal(called[key].numpy(), direct[key], err_msg=key)
    two = golden.forward("nemo", templates, points)
    np.testing.assert_array_equal(two["features_3d"].numpy(), want["features_3d"])
    with pytest.raises(AttributeError, match="Unknown run type"):
        golden.forward("depth")
    # torch.stack of loaded NeMOs' features (the several-NeMO examples) decodes row by row.
    batch = torch.stack([updated[0], updated[0]])
    rows = golden.decode_images(queries.repeat(2, 1, 1, 1, 1), batch)
    np.testing.assert_array_equal(rows["conf"][1].numpy(), direct["conf"][0])


def test_sample_points_drawn_as_the_official(golden):
    """A count of sample points is drawn as the official draws it, torch.rand(b, n, 3) * 2 - 1
    from torch's global generator: torch.manual_seed fixes the NeMO as it fixes theirs."""
    images = torch.rand(1, 2, 3, golden.image_size, golden.image_size)
    torch.manual_seed(7)
    nemo = golden.encode_images(images, 40)
    torch.manual_seed(7)
    np.testing.assert_array_equal(nemo["sample_points"].numpy(), (torch.rand(1, 40, 3) * 2 - 1).numpy())
    seeded = golden.encode_images(images, 40, seed=3)  # nemo_cpp's own draw, as the core's
    np.testing.assert_array_equal(seeded["sample_points"].numpy(),
                                  golden._core.encode_images(images.numpy(), 40, seed=3)["sample_points"])


def test_module_habits(golden, caplog):
    assert golden.to(torch.device("cpu")) is golden and golden.cpu() is golden
    assert golden.eval() is golden and golden.training is False
    model_eval = golden.eval  # run_decoder_on_image.py's `model.eval` without a call: harmless
    assert callable(model_eval)
    with caplog.at_level(logging.WARNING, logger="nemo_cpp"):
        assert golden.train() is golden and golden.training is True
    assert "inference-mode results only" in caplog.text
    golden.eval()
    assert golden.image_size == golden.input_size == 32  # the core model's attributes


def test_extract_feature_is_the_reference_backbone(golden):
    """The ViT tokens of the golden templates, channels first as the official returns them,
    against the PyTorch reference's (tests/golden, the backbone.tokens stage)."""
    from conftest import relative_l2

    model_dir = os.path.basename(os.path.dirname(GOLDEN))
    inputs, enc = load_golden(model_dir, "inputs.safetensors"), load_golden(model_dir, "encoder.safetensors")
    images = torch.from_numpy(inputs["templates"]).permute(0, 3, 1, 2)  # normalized, [t, 3, S, S]
    got = golden.extract_feature(images)
    tokens = enc["backbone.tokens"]  # [t, g*g, D]
    g = int(round(tokens.shape[1] ** 0.5))
    want = tokens.reshape(tokens.shape[0], g, g, -1).transpose(0, 3, 1, 2)
    assert isinstance(got, torch.Tensor) and tuple(got.shape) == want.shape
    assert relative_l2(got.numpy(), want) < 1e-5  # the golden backbone test's bound
    with pytest.raises(ValueError, match="multiple of the patch"):
        golden.extract_feature(torch.zeros(1, 3, images.shape[2] + 1, images.shape[2] + 1))
    with pytest.raises(ValueError, match=r"\[b, 3, s, s\]"):
        golden.extract_feature(torch.zeros(1, 3, 28, 42))


def test_loaders_give_tensors(official, nemo_cpp):
    _, utils, _ = official
    scene = os.path.join(ROOT, "weights", "default", "demo", "scene.png")
    one = utils.load_image(scene, device=torch.device("cpu"), normalize=False)
    assert isinstance(one, torch.Tensor) and tuple(one.shape) == (1, 3, 224, 224)
    np.testing.assert_array_equal(one.numpy(), nemo_cpp.load_image(scene))
    both = utils.load_images([scene, scene], size=32)
    assert tuple(both.shape) == (2, 3, 32, 32)
    frame = (np.arange(48 * 64 * 3) % 256).astype(np.uint8).reshape(48, 64, 3)
    crop = utils.center_crop(frame)
    assert crop.shape == (48, 48, 3) and np.shares_memory(crop, frame)
    np.testing.assert_array_equal(crop, frame[:, 8:56])
    t = utils.image_to_tensor(crop, device="cpu")
    np.testing.assert_array_equal(t.numpy(), nemo_cpp.image_to_tensor(crop))


def test_nemo_pt_both_ways(golden, official, tmp_path, nemo_cpp):
    """save_nemo's NeMO.pt is torch's own format: torch.load reads it, each record's data
    64-byte aligned as torch writes them; a NeMO.pt from torch.save comes back as tensors."""
    _, utils, _ = official
    images = torch.rand(1, 2, 3, 32, 32)
    nemo = golden.encode_images(images, 60, seed=1)
    nemo["scale_factor"] = None
    path = str(tmp_path / "mug" / "NeMO.pt")
    os.makedirs(os.path.dirname(path))
    utils.save_nemo(nemo, path)
    theirs = torch.load(path)
    assert set(theirs) == set(nemo)
    for key, value in nemo.items():
        if isinstance(value, torch.Tensor):
            assert theirs[key].dtype == torch.float32 and torch.equal(theirs[key], value), key
        else:
            assert theirs[key] == value, key
    with zipfile.ZipFile(path) as z:
        infos = z.infolist()
        assert [i.filename for i in infos][:2] == ["archive/data.pkl", "archive/byteorder"]
        with open(path, "rb") as f:
            for info in infos:  # the local header is 30 bytes + name + extra
                f.seek(info.header_offset + 26)
                n, m = np.frombuffer(f.read(4), "<u2")
                assert (info.header_offset + 30 + n + m) % 64 == 0, info.filename
    back = utils.load_nemo(path, device="cpu")
    assert torch.equal(back["features_3d_updated"], nemo["features_3d_updated"])
    assert back["model_fingerprint"] == golden.identity  # kept: the dict saves as .nemo too
    utils.save_nemo(back, str(tmp_path / "again.nemo"))

    # torch.save of the official dict (a tensor that requires grad, as run_encoder.py's
    # features_3d_updated outside no_grad; float64 and int entries) -> ours.
    official_dict = {k: v.clone() for k, v in nemo.items() if isinstance(v, torch.Tensor)}
    official_dict["features_3d_updated"].requires_grad_(True)
    official_dict.update(scale_factor=0.25, extra=torch.arange(3), K=torch.eye(3, dtype=torch.float64))
    pt = str(tmp_path / "theirs.pt")
    torch.save(official_dict, pt)
    mine = utils.load_nemo(pt)
    assert mine["scale_factor"] == 0.25
    assert torch.equal(mine["features_3d_updated"], nemo["features_3d_updated"])
    assert "model_fingerprint" not in mine
    maps = golden.decode_images(images, mine["features_3d_updated"])
    assert torch.equal(maps["conf"], golden.decode_images(images, nemo["features_3d_updated"])["conf"])
    # Written without torch, and nothing half-written on failure.
    with pytest.raises(ValueError, match="No key `scale_factor`"):
        utils.save_nemo({"features_3d_updated": nemo["features_3d_updated"]}, str(tmp_path / "x.pt"))
    with pytest.raises(TypeError, match=r"the NeMO\['bad'\] is of type object"):
        nemo_cpp.save_nemo(dict(nemo, bad=object()), str(tmp_path / "x.pt"))
    assert sorted(os.listdir(tmp_path)) == ["again.nemo", "mug", "theirs.pt"]


def test_without_torch(nemo_cpp, tmp_path):
    """The namespace imports and works without torch: numpy out, the torch-only helpers
    name what is missing, NeMO.pt files written and read."""
    code = f"""
import sys
sys.modules["torch"] = None  # import torch fails
import numpy as np
from nemo_cpp import utils, visualization
from nemo_cpp.model import Model
m = Model.from_checkpoint({GOLDEN!r})
img = np.random.default_rng(0).random((1, 1, 3, 32, 32), np.float32)
nemo = m.encode_images(img, 30, seed=2)
assert type(nemo["features_3d"]) is np.ndarray
nemo["scale_factor"] = None
utils.save_nemo(nemo, {str(tmp_path / "n.pt")!r})
back = utils.load_nemo({str(tmp_path / "n.pt")!r})
maps = m.decode_images(img, back["features_3d_updated"])
assert visualization.get_prediction_image_from_decoder_output(img, maps)[0].dtype == np.uint8
try:
    utils.scale_images(maps["mask"], 8, 8)
except ImportError as e:
    print(e)
"""
    package_dir = os.path.dirname(os.path.dirname(nemo_cpp.__file__))
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=package_dir)).stdout
    assert out.strip() == "scale_images needs torch (Debian: apt-get install python3-torch)"


def lightning_checkpoint(path):
    """The golden model as the published checkpoint is laid out (Lightning dict, `model.`
    prefix, an OmegaConf config), as tests/reference/test_convert.py writes it."""
    from omegaconf import OmegaConf

    sys.path.insert(0, os.path.join(ROOT, "tests", "reference"))
    import make_golden
    import nemo_ref
    import safetensors_io

    model = make_golden.model_from_file(path)
    tensors, meta, _ = safetensors_io.load(path)
    arch = nemo_ref.Arch.from_weights(json.loads(meta["config"]), {k: v.shape for k, v in tensors.items()})
    return {"epoch": 3, "state_dict": {"model." + k: v.clone() for k, v in model.state_dict().items()},
            "hyper_parameters": {"config": OmegaConf.create(arch.config())}}


def test_official_checkpoint(golden, tmp_path, monkeypatch, caplog):
    """Model.from_checkpoint of the official .pth: converted in process once (one log line),
    then from the cache; the golden model's numbers; the checkpoint's dict too; a file that
    names code to run is refused without running it."""
    from nemo_cpp.model import Model

    ckpt = lightning_checkpoint(GOLDEN)
    pth = str(tmp_path / "checkpoint.pth")
    torch.save(ckpt, pth)
    cache = tmp_path / "cache"
    monkeypatch.setenv("NEMO_CACHE_DIR", str(cache))
    with caplog.at_level(logging.WARNING, logger="nemo_cpp"):
        first = Model.from_checkpoint(pth, device="cpu")
    lines = [r.getMessage() for r in caplog.records if "converted" in r.getMessage()]
    assert len(lines) == 1 and lines[0].startswith(f"nemo-cpp: converted {pth} to the engine's weights, once: {cache}")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="nemo_cpp"):
        second = Model.from_checkpoint(pth)
    assert "converted" not in caplog.text and second.path == first.path
    images = torch.rand(1, 2, 3, 32, 32)
    want = golden.encode_images(images, 50, seed=4)
    for model in (first, Model.from_checkpoint(ckpt)):
        got = model.encode_images(images, 50, seed=4)
        assert torch.equal(got["features_3d_updated"], want["features_3d_updated"])
    monkeypatch.setenv("NEMO_CACHE_DIR", "off")  # converted again, nothing left behind
    Model.from_checkpoint(pth)
    assert sorted(os.listdir(tmp_path)) == ["cache", "checkpoint.pth"]

    sentinel = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {sentinel}",))

    evil = str(tmp_path / "evil.pth")
    torch.save(dict(ckpt, hyper_parameters={"config": Evil()}), evil)
    with pytest.raises(OSError, match=r"evil\.pth: refused, nothing converted: .* names posix\.system"):
        Model.from_checkpoint(evil)
    assert not sentinel.exists()


def pnp_case(S):
    angle = 0.3
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
    T[:3, 3] = [0.05, -0.02, 0.4]
    K = np.array([[1000.0, 0, 112], [0, 1000, 112], [0, 0, 1]], np.float32)  # the examples' camera
    pts, conf = synthetic_maps(S, T, K.astype(np.float64), np.array([0, 0, 224, 224]), outliers=30)
    return T, K, {"pts3d": torch.from_numpy(pts)[None, None], "conf": torch.from_numpy(conf)[None, None]}


def test_pnp_official_call(golden, capsys):
    """forward("pnp_pose_estimation") as run_pnp_on_camera_feed.py calls it: the official's
    cv2.solvePnPRansac on the same points, so the same pose as that call made here; the
    demo's intrinsics (1, 4, 3, 3) for one crop use the first; method="engine" the engine's
    RANSAC; too few confident pixels: None and the official's message."""
    cv2 = pytest.importorskip("cv2")
    S = 56
    T, K, maps = pnp_case(S)
    box = torch.tensor([[0, 0, 224, 224]])[:, None, :]  # [t, 1, 4] int64, as the examples
    intrinsic = torch.from_numpy(K)[None, None].numpy()  # [1, t, 3, 3] float32
    args = dict(conf_threshold=1.2, reprojectionError=2.0, confidence=0.99999, iterationsCount=500,
                min_inlier_ratio=0.0, verbose=False)
    poses = golden.forward("pnp_pose_estimation", maps, box, intrinsic, nemo_scale_factor=1.0, **args)
    assert len(poses) == 1 and poses[0].dtype == np.float64

    # The reference: the official's correspondences for a box (0, 0, 224, 224) of an S x S
    # crop -- pixel (u, v) -> (u, v), the camera scaled by S / 224 -- and its OpenCV call.
    s = S / 224
    v, u = np.mgrid[0:S, 0:S]
    pts2d = np.stack([u.ravel(), v.ravel()], 1).astype(np.float32)
    Ks = K.astype(np.float64) * s
    Ks[2, 2] = 1
    ok, rvec, tvec, _ = cv2.solvePnPRansac(maps["pts3d"].numpy().reshape(-1, 3), pts2d, Ks, None,
                                           flags=cv2.SOLVEPNP_SQPNP, iterationsCount=500,
                                           reprojectionError=2.0, confidence=0.99999)
    assert ok
    want = np.eye(4)
    want[:3, :3], want[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    np.testing.assert_array_equal(poses[0], want)
    np.testing.assert_allclose(poses[0], T, atol=1e-3)

    demo = golden.forward("pnp_pose_estimation", maps, box[:1], np.repeat(intrinsic, 4, axis=1), **args)
    np.testing.assert_array_equal(demo[0], want)
    engine = golden.forward("pnp_pose_estimation", maps, box, intrinsic, method="engine", **args)
    np.testing.assert_allclose(engine[0], T, atol=1e-3)

    capsys.readouterr()
    dim = dict(maps, conf=torch.ones_like(maps["conf"]))
    assert golden.forward("pnp_pose_estimation", dim, box, intrinsic, **args) == [None]
    assert capsys.readouterr().out == "Not enough valid points for image 0, skipping PnP\n"
    with pytest.raises(ValueError, match="Bounding Box is not rectangular"):
        golden.forward("pnp_pose_estimation", maps, torch.tensor([[0, 0, 224, 200]]), intrinsic, **args)
    with pytest.raises(ValueError, match=r"intrinsic: one per crop \(2\) or one for all expected, got 0"):
        two = {k: v.repeat(1, 2, *[1] * (v.dim() - 2)) for k, v in maps.items()}
        golden.forward("pnp_pose_estimation", two, box, np.zeros((0, 3, 3)), **args)
