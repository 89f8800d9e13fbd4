"""nemo.cpp as a Python module: the official `nemolib.model.Model` surface on the C++ engine.

    import nemo_cpp
    model = nemo_cpp.Model.from_checkpoint("model.safetensors")
    nemo = model.encode_images(images, 1500)          # images [b, t, 3, H, W] in [0, 1]
    out = model.decode_images(queries, nemo["features_3d_updated"])
    poses = model.forward("pnp_pose_estimation", out, boxes, intrinsics, conf_threshold=1.2)
    nemo_cpp.save_nemo(nemo, "obj.nemo"); nemo = nemo_cpp.load_nemo("obj.nemo")
    detection = model.detect(nemo, image)           # beyond the official surface, with
    stream = nemo_cpp.Stream(model, [nemo])         # detection_poses and Stream.decode

numpy arrays in and out (torch tensors are accepted, torch is never imported). Bad shapes
and values raise ValueError, unreadable or malformed files OSError, with the engine's
message. The GIL is released while the engine runs.
"""
from ._core import Detection, Model, PoseResult, Stream, load_image, load_nemo, save_nemo

__all__ = ["Detection", "Model", "PoseResult", "Stream", "load_image", "load_nemo", "save_nemo"]
