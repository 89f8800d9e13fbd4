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

nemo_cpp.model, nemo_cpp.utils and nemo_cpp.visualization carry the official nemolib
modules' names (an official script runs with `nemolib` replaced by `nemo_cpp` in its
imports): torch tensors in and out there when torch is installed, the official checkpoint
(.pth) converted in process, the official PnP call, the official pictures.
"""
import numpy as _np

from . import _core
from ._core import Detection, Model, PoseResult, Stream, image_to_tensor, load_image
# Reconstruction, ICP with depth and alignment (Model.reconstruct and Model.refine_pose too).
from ._core import (align_poses, apply_alignment, axis_angle_to_rotation, file_fingerprint,
                    load_depth, load_sample_points, pose_box)
from . import _nemo_pt

__all__ = ["Detection", "Model", "PoseResult", "Stream", "center_crop", "image_to_tensor",
           "load_image", "load_images", "load_nemo", "save_nemo",
           "align_poses", "apply_alignment", "axis_angle_to_rotation", "file_fingerprint",
           "load_depth", "load_sample_points", "pose_box", "checkpoint_weights"]

_NEMO_KEYS = ("distances", "gradients", "surface_points", "sample_points", "features_3d",
              "features_3d_updated")
_RECORD_KEYS = ("model_fingerprint", "num_templates", "image_size", "mesh_to_nemo")


def checkpoint_weights(path):
    """The official checkpoint (checkpoint.pth / .ckpt) converted once into the engine's
    weights file in the cache (the packing cache's directory), and that file's path: for
    Model.from_checkpoint here or the nemo command (nemo_cpp.model.Model.from_checkpoint
    takes the .pth itself). Needs torch; our safetensors files come back as they are."""
    from . import _checkpoint  # imports torch

    return _checkpoint.checkpoint_weights(path)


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
    files, or a NeMO.pt (torch.save of the official dict, or save_nemo's), read by the
    converter's safe unpickler (weights/safe_pickle.py: no code the file names runs, no
    torch). An official NeMO.pt records no model: decode its features_3d_updated (the
    official way), or set the dict's model_fingerprint, num_templates and image_size to save
    it as .nemo (save_nemo's NeMO.pt keeps them). device: None or "cpu", as the official
    load_nemo's."""
    if device is not None and str(device) != "cpu":
        raise ValueError(f"nemo_cpp runs on the CPU; device {device} is not available")
    with open(path, "rb") as f:
        head = f.read(9)
    if len(head) == 9 and head[8:9] == b"{":  # safetensors: 8-byte header length, then JSON
        return _core.load_nemo(path)
    obj = _nemo_pt.load(path)
    if not isinstance(obj, dict) or any(k not in obj for k in _NEMO_KEYS):
        raise OSError(f"{path}: not a NeMO (a dict with {', '.join(_NEMO_KEYS)})")
    nemo = {}
    for key in _NEMO_KEYS:
        a = obj[key]
        if not isinstance(a, _np.ndarray) or a.ndim not in (2, 3) or a.dtype.kind != "f":
            raise OSError(f"{path}: NeMO entry {key} is not a [1, n, c] or [n, c] float tensor")
        a = _np.ascontiguousarray(a, dtype=_np.float32)
        nemo[key] = a if a.ndim == 3 else a[None]
    scale = obj.get("scale_factor")
    nemo["scale_factor"] = None if scale is None else float(scale)
    for key in _RECORD_KEYS:  # what save_nemo's NeMO.pt keeps beside the official keys
        if key in obj:
            nemo[key] = obj[key]
    return nemo


def save_nemo(nemo_data, out_path):
    """Writes one NeMO (a dict of encode_images' form) atomically: a path ending in .pt or
    .pth as a NeMO.pt in torch's own zip format (what the official load_nemo and torch.load
    read; written without torch; every entry of the dict kept, so the model record comes
    back with load_nemo), any other as a .nemo file (batch 1; scale_factor other than None
    refused: pass it to PnP as nemo_scale_factor)."""
    if not str(out_path).endswith((".pt", ".pth")):
        return _core.save_nemo(nemo_data, out_path)
    if "features_3d_updated" not in nemo_data:
        raise ValueError("save_nemo: no key `features_3d_updated`, make sure you embedded the "
                         "3d points into the features (point_encoder)")
    _nemo_pt.save(dict(nemo_data), out_path)
