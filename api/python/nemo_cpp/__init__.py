"""nemo.cpp as a Python module: the official `nemolib.model.Model` surface on the C++ engine.

    import nemo_cpp
    model = nemo_cpp.Model.from_checkpoint("model.safetensors")
    images = nemo_cpp.load_images(paths, model.image_size)[None]  # the official pixels
    nemo = model.encode_images(images, 1500)          # images [b, t, 3, H, W] in [0, 1]
    out = model.decode_images(queries, nemo["features_3d_updated"])
    poses = model.forward("pnp_pose_estimation", out, boxes, intrinsics, conf_threshold=1.2)
    nemo_cpp.save_nemo(nemo, "obj.nemo"); nemo = nemo_cpp.load_nemo("obj.nemo")
    detection = model.detect(nemo, image)           # beyond the official surface, with
    stream = nemo_cpp.Stream(model, [nemo])         # detection_poses and Stream.decode
    cloud = model.reconstruct(nemo, views, intrinsic=K)  # points, colors, view poses
    icp = model.refine_pose(pose, row_maps, box, K, nemo_cpp.load_depth("d.png"), nemo)

numpy arrays in and out (torch tensors are accepted, torch is never imported). Bad shapes
and values raise ValueError, unreadable or malformed files OSError, with the engine's
message. The GIL is released while the engine runs. The engine's notes (the packing cache's)
are records of logging.getLogger("nemo_cpp").
"""
import numpy as _np

from . import _core
from ._core import Detection, Model, PoseResult, Stream, image_to_tensor, load_image, save_nemo
# Reconstruction, ICP with depth and alignment (Model.reconstruct and Model.refine_pose too).
from ._core import (align_poses, apply_alignment, axis_angle_to_rotation, file_fingerprint,
                    load_depth, load_sample_points)

__all__ = ["Detection", "Model", "PoseResult", "Stream", "center_crop", "image_to_tensor",
           "load_image", "load_images", "load_nemo", "save_nemo",
           "align_poses", "apply_alignment", "axis_angle_to_rotation", "file_fingerprint",
           "load_depth", "load_sample_points"]

_NEMO_KEYS = ("distances", "gradients", "surface_points", "sample_points", "features_3d",
              "features_3d_updated")


# ---- images: the official loaders (nemolib.utils) -----------------------------------------

def load_images(paths, *args, **kwargs):
    """Image files as the official load_images: load_image of each, [B, 3, size, size]."""
    return _np.concatenate([load_image(p, *args, **kwargs) for p in paths])


def center_crop(img):
    """The centre square of the shorter side of an [H, W(, C)] array (a view), as the
    official center_crop: offsets (H - s) // 2 and (W - s) // 2."""
    h, w = img.shape[:2]
    s = min(h, w)
    top, left = (h - s) // 2, (w - s) // 2
    return img[top:top + s, left:left + s]


def load_nemo(path, device=None):
    """A NeMO file as encode_images' dict ([1, n, ...] arrays, scale_factor): our .nemo
    files, or an official NeMO.pt (torch.save of the official dict), read by the converter's
    safe unpickler (weights/safe_pickle.py: no code the file names runs, no torch). A NeMO.pt
    records no model: decode its features_3d_updated (the official way), or set the dict's
    model_fingerprint, num_templates and image_size to save it as .nemo. device: None or
    "cpu", as the official load_nemo's."""
    if device is not None and str(device) != "cpu":
        raise ValueError(f"nemo_cpp runs on the CPU; device {device} is not available")
    with open(path, "rb") as f:
        head = f.read(9)
    if len(head) == 9 and head[8:9] == b"{":  # safetensors: 8-byte header length, then JSON
        return _core.load_nemo(path)
    from . import _safe_pickle

    try:
        obj, _ = _safe_pickle.load(path)
    except _safe_pickle.ReadError as e:  # Refused too
        raise OSError(f"{path}: {e.detail}") from None
    if not isinstance(obj, dict) or any(k not in obj for k in _NEMO_KEYS):
        raise OSError(f"{path}: not a NeMO (a dict with {', '.join(_NEMO_KEYS)})")
    nemo = {}
    for key in _NEMO_KEYS:
        t = obj[key]
        if not isinstance(t, _safe_pickle.Tensor) or len(t.shape) not in (2, 3):
            raise OSError(f"{path}: NeMO entry {key} is not a [1, n, c] or [n, c] tensor")
        a = _np.ascontiguousarray(t.float32(), dtype=_np.float32)
        nemo[key] = a if a.ndim == 3 else a[None]
    scale = obj.get("scale_factor")
    nemo["scale_factor"] = None if scale is None else float(scale)
    return nemo
