"""nemolib.model's Model on the engine: `from nemo_cpp.model import Model`, and an official
script runs with `nemolib` replaced by `nemo_cpp` in its imports.

What it returns is what the official returns: torch tensors when torch is installed (numpy
arrays when it is not), the NeMO and map dicts of the official keys, PnP poses as 4x4
float64 arrays or None. The model is callable, `model("xyz", images=..., features_3d=...)`,
as an nn.Module; to(device), eval() and train() return it. The engine computes
inference-mode results whatever the mode: BatchNorm with its running statistics, as the
official model after eval() (docs/usage.md, "Python", on the official's own training mode).

forward("pnp_pose_estimation") runs the official's OpenCV call by default (cv2.solvePnPRansac,
SQPnP, the same arguments, on the same 2D-3D points), so poses equal the official's on the
same maps; method="engine" runs the engine's bounded RANSAC (nemo_cpp.Model's, the C API's
and the CLI's) instead.
"""
import numpy as np

from . import _checkpoint, _core, _torch
from .utils import MaybeToTensor  # noqa: F401  (nemolib.model defines it too)

__all__ = ["Model", "MaybeToTensor"]

_MIN_POINTS = 16 * 16  # the official's minimum of confident pixels for PnP


class Model:
    """The official Model's surface over a loaded nemo_cpp.Model (`core`). Other
    attributes are the core model's (image_size, identity, detect, reconstruct, ...; those
    return numpy arrays)."""

    def __init__(self, core, device=None):
        self._core = core
        self._device = _torch.device_of(device)
        self.training = False

    @classmethod
    def from_checkpoint(cls, ckpt, device=None, precision="f32", threads=None):
        """A weights file: ours (.safetensors, converted or pre-packed) or the official
        checkpoint (.pth / .ckpt, or its dict), converted in process once and cached
        (nemo_cpp.checkpoint_weights). precision and threads as nemo_cpp.Model's."""
        with _checkpoint.weights_file(ckpt) as path:
            return cls(_core.Model.from_checkpoint(path, precision, threads), device)

    def __getattr__(self, name):
        core = self.__dict__.get("_core")
        if core is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(core, name)

    def __repr__(self):
        return f"nemo_cpp.model.Model({self._core.path!r}, {self._core.precision})"

    # ---- nn.Module's habits ----------------------------------------------------------------

    def to(self, device):
        """Results go to `device` from now on (the engine itself runs on the CPU)."""
        self._device = _torch.device_of(device)
        return self

    def cpu(self):
        return self.to("cpu")

    def eval(self):
        self.training = False
        return self

    def train(self, mode=True):
        """Sets `training`, as nn.Module.train; results stay inference-mode ones."""
        if mode and not self.training:
            _torch.log.warning("nemo_cpp computes inference-mode results only (BatchNorm with its "
                               "running statistics); train() changes the flag, not the results")
        self.training = bool(mode)
        return self

    def __call__(self, *args, **kwargs):
        return self.forward(*args, **kwargs)

    def _out(self, x):
        return _torch.tensors(x, self._device)

    # ---- the official methods --------------------------------------------------------------

    def encode_images(self, images, sample_points=1000, seed=None):
        """images [b, t, 3, H, W] in [0, 1] (template views, the first the anchor);
        sample_points [b, n, 3] or a count: with torch and no seed drawn as the official
        draws them, torch.rand(b, n, 3) * 2 - 1 from torch's global generator (so
        torch.manual_seed fixes them); else uniform in [-1, 1]^3 from `seed`."""
        torch = _torch.torch
        if isinstance(sample_points, int) and seed is None and torch is not None and sample_points > 0:
            b = images.shape[0] if images.ndim == 5 else 1  # the core names a bad shape
            sample_points = torch.rand(b, sample_points, 3) * 2 - 1
        return self._out(self._core.encode_images(images, sample_points, seed))

    def decode_images(self, images, features_3d, force=False):
        """images [b, t, 3, H, W] against features_3d [b, n, d] (or a NeMO dict)."""
        return self._out(self._core.decode_images(images, features_3d, force))

    def point_encoder(self, points):
        return self._out(self._core.point_encoder(points))

    def forward(self, run, *args, **kwargs):
        """"nemo": encode_images, "xyz": decode_images, "pnp_pose_estimation":
        pnp_pose_estimation."""
        if run == "nemo":
            return self.encode_images(*args, **kwargs)
        if run == "xyz":
            return self.decode_images(*args, **kwargs)
        if run == "pnp_pose_estimation":
            return self.pnp_pose_estimation(*args, **kwargs)
        raise AttributeError(f"Unknown run type {run=}")

    def extract_feature(self, x):
        """Normalized images [b, 3, s, s] -> the DINOv2 ViT's last-layer tokens after its final
        norm, [b, D, s/14, s/14] (get_intermediate_layers(x, n=1)[0] reshaped, as the official)."""
        return self._out(self._core.extract_feature(x))

    def pnp_pose_estimation(self, xyz_results, scene_bboxes, intrinsic, conf_threshold=0.1,
                            nemo_scale_factor=1.0, confidence=0.99999, iterationsCount=100_000,
                            reprojectionError=5, min_inlier_ratio=0.0, verbose=False,
                            method="opencv"):
        """A pose (4x4 float64, object to camera) or None per decoded crop (b * t of them):
        crop k was cut along scene_bboxes[k] (square, x0, y0, x1, y1 in camera pixels) from
        an image of the camera intrinsic[k] ([..., 3, 3]); one box or one camera may serve
        every crop, and more cameras than crops (the official demo's) use the first.
        method "opencv": the official's cv2.solvePnPRansac call (needs OpenCV); "engine":
        the engine's bounded RANSAC with the same arguments."""
        pts3d, conf = _torch.numpy(xyz_results["pts3d"]), _torch.numpy(xyz_results["conf"])
        if pts3d.ndim != 5 or pts3d.shape[-1] != 3 or conf.shape != pts3d.shape[:4]:
            raise ValueError(f"xyz_results: pts3d must be [b, t, S, S, 3] and conf [b, t, S, S], "
                             f"got {pts3d.shape} and {conf.shape}")
        crops = pts3d.shape[0] * pts3d.shape[1]
        boxes = _torch.numpy(scene_bboxes).reshape(-1, 4)
        K = _torch.numpy(intrinsic).reshape(-1, 3, 3)
        for what, n in (("scene_bboxes", len(boxes)), ("intrinsic", len(K))):
            if n != 1 and n < crops:
                raise ValueError(f"{what}: one per crop ({crops}) or one for all expected, got {n}")
        boxes, K = boxes[:crops], K[:crops]
        if method == "engine":
            return [r.T for r in self._core.estimate_poses(
                {"pts3d": pts3d, "conf": conf}, boxes, K, conf_threshold=conf_threshold,
                nemo_scale_factor=nemo_scale_factor, confidence=confidence,
                iterationsCount=iterationsCount, reprojectionError=reprojectionError,
                min_inlier_ratio=min_inlier_ratio, verbose=verbose)]
        if method != "opencv":
            raise ValueError(f'method: "opencv" or "engine", got {method!r}')
        return _opencv_poses(pts3d, conf, boxes, K, conf_threshold, nemo_scale_factor,
                             dict(confidence=confidence, iterationsCount=iterationsCount,
                                  reprojectionError=reprojectionError),
                             min_inlier_ratio, verbose)


def _opencv_poses(pts3d, conf, boxes, K, conf_threshold, nemo_scale_factor, ransac,
                  min_inlier_ratio, verbose):
    """The official _pnp_pose_estimation's points and call: pixel (u, v) of an S x S crop
    is the 2D point (u + x0 * S / side, v + y0 * S / side) of the camera scaled by
    S / side; its pts3d value times nemo_scale_factor the 3D point; pixels with conf >
    conf_threshold take part. The arithmetic keeps the official's dtypes, so that the
    points OpenCV gets are the official's to the bit (the official hard-codes S = 224)."""
    try:
        import cv2
    except ImportError:
        raise ImportError('forward("pnp_pose_estimation") runs the official OpenCV call, which '
                          "needs OpenCV (Debian: apt-get install python3-opencv); "
                          'method="engine" runs without it') from None
    b, t, S, W, _ = pts3d.shape
    side = boxes[:, 2] - boxes[:, 0]
    if not (side == boxes[:, 3] - boxes[:, 1]).all():
        raise ValueError("Bounding Box is not rectangular!")
    scale = W / side  # arrays throughout: numpy's array rules, as the official's
    x_off, y_off = boxes[:, 0] * scale, boxes[:, 1] * scale
    rows, cols = np.indices((S, W)).reshape(2, -1)
    poses = []
    for k in range(b * t):
        kb = k if len(boxes) > 1 else 0
        Kk = (K[k if len(K) > 1 else 0] * scale[kb:kb + 1, None, None])[0]
        Kk[2, 2] = 1
        points_2d = np.stack([cols, rows], axis=1).astype(np.float32)
        points_2d[:, 0] += x_off[kb:kb + 1]
        points_2d[:, 1] += y_off[kb:kb + 1]
        points_3d = pts3d.reshape(b * t, S * W, 3)[k].astype(np.float32)
        points_3d *= float(nemo_scale_factor)
        valid = conf.reshape(b * t, S * W)[k] > conf_threshold
        valid_2d, valid_3d = points_2d[valid], points_3d[valid]
        if len(valid_3d) < _MIN_POINTS:
            print(f"Not enough valid points for image {k}, skipping PnP")
            poses.append(None)
            continue
        try:
            ok, rvec, tvec, inliers = cv2.solvePnPRansac(valid_3d, valid_2d, Kk, None,
                                                         flags=cv2.SOLVEPNP_SQPNP, **ransac)
        except cv2.error as e:
            print(f"Error in PnP for image {k}: {e}")
            ok = False
        if ok and inliers is not None:
            ratio = len(inliers) / len(valid_2d)
            if verbose:
                print(f"PnP Inlier Ratio: {ratio:.2%}")
            ok = ratio >= min_inlier_ratio
        if not ok:
            print(f"Failed to run PnP for image {k}")
            poses.append(None)
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = tvec.ravel()
        poses.append(T)
    return poses
