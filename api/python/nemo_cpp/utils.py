"""nemolib.utils' names, so that an official script runs with `nemolib` replaced by
`nemo_cpp` in its imports: the loaders and NeMO files on the engine, and the official
helpers the examples call (get_3d_bbox, rodrigues_rotation, batch_transform_points,
masks_to_bounding_boxes, scale_images, confidence_to_imgs, MaybeToTensor, to_numpy).

With torch installed, what these return is torch tensors, as the official's (images,
NeMOs); without it the loaders return numpy arrays and the torch-only helpers
(rodrigues_rotation, batch_transform_points, scale_images) say that torch is missing.
confidence_to_imgs needs matplotlib (its colormaps), masks_to_bounding_boxes OpenCV, as the
official's do.
"""
import numpy as np

from . import _torch, center_crop
from . import image_to_tensor as _image_to_tensor, load_image as _load_image
from . import load_images as _load_images, load_nemo as _load_nemo, save_nemo as _save_nemo
from ._torch import tensors as _tensors

__all__ = ["MaybeToTensor", "batch_transform_points", "center_crop", "confidence_to_imgs",
           "get_3d_bbox", "image_to_tensor", "load_image", "load_images", "load_nemo",
           "masks_to_bounding_boxes", "rodrigues_rotation", "save_nemo", "scale_images",
           "to_numpy"]

def _colormap(name):
    try:
        import matplotlib
    except ImportError:
        raise ImportError("confidence_to_imgs needs matplotlib for its colormaps "
                          "(Debian: apt-get install python3-matplotlib)") from None
    return matplotlib.colormaps[name]


def _cv2(what):
    try:
        import cv2
    except ImportError:
        raise ImportError(f"{what} needs OpenCV (Debian: apt-get install python3-opencv)") from None
    return cv2


# ---- images and NeMO files: the engine's loaders, torch tensors out --------------------------

def load_image(path, size=224, device=None, normalize=False, **kwargs):
    """The official load_image: [1, 3, size, size] in [0, 1] (nemo_cpp.load_image; its crop
    option too); a tensor on `device`."""
    return _tensors(_load_image(path, size, None, normalize, **kwargs), _torch.device_of(device))


def load_images(paths, size=224, device=None, normalize=False, **kwargs):
    """load_image of each file, [B, 3, size, size]."""
    return _tensors(_load_images(paths, size, None, normalize, **kwargs), _torch.device_of(device))


def image_to_tensor(img, size=224, device=None, normalize=False, **kwargs):
    """8-bit RGB pixels [H, W, 3] (a numpy array or a PIL RGB image) as the official
    image_to_tensor gives them: [1, 3, size, size], Pillow's bicubic resize."""
    return _tensors(_image_to_tensor(img, size, None, normalize, **kwargs), _torch.device_of(device))


def load_nemo(path, device=None):
    """A NeMO.pt (the official's or save_nemo's) or a .nemo file as the official load_nemo
    returns it: the dict, tensors on `device`."""
    return _tensors(_load_nemo(path), _torch.device_of(device))


def save_nemo(nemo_data, out_path):
    """The official save_nemo: the dict must hold features_3d_updated and scale_factor;
    written as a NeMO.pt in torch's format (nemo_cpp.save_nemo: a .nemo file for a path
    ending in .nemo)."""
    for key, why in (("features_3d_updated", "make sure you embedded the 3d points into the features!"),
                     ("scale_factor", "make sure to set a scale to be able to estimate proper object size!")):
        if key not in nemo_data:
            raise ValueError(f"No key `{key}`, {why}")
    _save_nemo(nemo_data, out_path)


def to_numpy(t):
    """A tensor as a numpy array (detached, on the CPU); an array as it is."""
    return _torch.numpy(t)


class MaybeToTensor:
    """torchvision's ToTensor, except that a tensor is returned as it is: a PIL image or an
    [H, W(, C)] array -> [C, H, W], 8-bit values divided by 255 (float32), other dtypes
    kept. A torch tensor with torch installed, else a numpy array."""

    def __call__(self, pic):
        if _torch.is_tensor(pic):
            return pic
        if not isinstance(pic, np.ndarray):  # a PIL image
            mode = getattr(pic, "mode", None)
            pic = np.array(pic)
            if mode == "1":
                pic = pic.astype(np.uint8) * 255
        if pic.ndim == 2:
            pic = pic[:, :, None]
        if pic.ndim != 3:
            raise ValueError(f"pic should be 2 or 3 dimensional, got {pic.ndim} dimensions")
        chw = np.ascontiguousarray(pic.transpose(2, 0, 1))
        if chw.dtype == np.uint8:
            chw = chw.astype(np.float32) / np.float32(255)
        return _tensors(chw)

    def __repr__(self):
        return "MaybeToTensor()"


# ---- the official helpers ------------------------------------------------------------------

def confidence_to_imgs(confidence, expected_max, colormap="jet"):
    """Maps of shape (b, h, w) as b RGB images (h, w, 3) in [0, 1] of matplotlib's
    `colormap`, value / expected_max; expected_max inf (or "inf"): the largest value over
    all maps plus 1e-5."""
    confidence = to_numpy(confidence)
    if confidence.ndim != 3:
        raise ValueError(f"confidence has to be of shape (b, h, w), got {confidence.shape}")
    cmap = _colormap(colormap)
    if expected_max == float("inf") or expected_max == "inf":
        expected_max = max(c.max() for c in confidence) + 1e-5
    return [cmap(c / expected_max)[..., :3] for c in confidence]


def get_3d_bbox(point_cloud):
    """The axis-aligned box of points (N, 3): (6,) = xmin, ymin, zmin, xmax, ymax, zmax."""
    if point_cloud.ndim != 2 or point_cloud.shape[1] != 3:
        raise ValueError(f"Input must have shape (N, 3), got {tuple(point_cloud.shape)}")
    if _torch.is_tensor(point_cloud):
        return _torch.torch.cat([point_cloud.min(dim=0).values, point_cloud.max(dim=0).values])
    return np.concatenate([point_cloud.min(axis=0), point_cloud.max(axis=0)])


def _torch_args(what, *arrays):
    """The arrays as tensors (numpy ones converted) and whether the caller gave numpy."""
    torch = _torch.need_torch(what)
    given_numpy = any(isinstance(a, np.ndarray) for a in arrays)
    return [torch.as_tensor(a) if a is not None else None for a in arrays], given_numpy


def _back(t, given_numpy):
    return t.numpy() if given_numpy else t


def rodrigues_rotation(axis, theta):
    """Rotations [N, 3, 3] by theta [N] radians about axis [N, 3] (normalized here):
    I + sin(theta) K + (1 - cos(theta)) K^2, K the cross-product matrix of the unit axis."""
    (axis, theta), given_numpy = _torch_args("rodrigues_rotation", axis, theta)
    torch = _torch.torch
    k = axis / torch.norm(axis, dim=-1, keepdim=True)
    K = torch.zeros(axis.shape[0], 3, 3, device=axis.device, dtype=axis.dtype)
    for (r, c), (i, sign) in {(0, 1): (2, -1), (0, 2): (1, 1), (1, 0): (2, 1),
                              (1, 2): (0, -1), (2, 0): (1, -1), (2, 1): (0, 1)}.items():
        K[:, r, c] = sign * k[:, i]
    eye = torch.eye(3, device=axis.device, dtype=axis.dtype).repeat(axis.shape[0], 1, 1)
    R = eye + torch.sin(theta)[..., None, None] * K + (1 - torch.cos(theta)[..., None, None]) * (K @ K)
    return _back(R, given_numpy)


def batch_transform_points(points, transformation=None, scale=None):
    """Points [B, N, 3] moved by transformation [B, 4, 4] (homogeneous, batched matrix
    product), then multiplied by scale [B]; either may be None."""
    (points, transformation, scale), given_numpy = _torch_args(
        "batch_transform_points", points, transformation, scale)
    torch = _torch.torch
    if points.dim() != 3 or points.shape[2] != 3:
        raise ValueError(f"`points` has to be of shape [B, N, 3], got {tuple(points.shape)}")
    b = points.shape[0]
    out = points.clone()
    if transformation is not None:
        if transformation.dim() != 3 or tuple(transformation.shape[-2:]) != (4, 4) or transformation.shape[0] != b:
            raise ValueError(f"`transformation` has to be of shape [{b}, 4, 4], got "
                             f"{tuple(transformation.shape)}")
        ones = torch.ones((*out.shape[:-1], 1), dtype=out.dtype, device=out.device)
        homogeneous = torch.cat([out, ones], dim=2).transpose(1, 2)  # [B, 4, N]
        out = torch.bmm(transformation.to(out.device), homogeneous).transpose(1, 2)[..., :3]
    if scale is not None:
        if scale.dim() != 1 or scale.shape[0] != b:
            raise ValueError(f"`scale` has to be of shape [{b}], got {tuple(scale.shape)}")
        out = scale.to(out.device)[..., None, None] * out
    return _back(out, given_numpy)


def masks_to_bounding_boxes(masks, confidences, minimum_area=0):
    """Per image of masks (B, 1, H, W): the 8-connected components of area >= minimum_area
    (OpenCV's labelling, in its order) as boxes (x_min, y_min, x_max, y_max), the mean of
    confidences (B, 1, H, W) over each, and each component as an (H, W) float mask."""
    cv2 = _cv2("masks_to_bounding_boxes")
    masks_np = to_numpy(masks).astype(np.uint8)
    conf_np = to_numpy(confidences).astype(np.float32)
    B, _, H, W = masks_np.shape
    boxes, confs, components = [], [], []
    for i in range(B):
        count, labels, stats, _ = cv2.connectedComponentsWithStats(masks_np[i, 0], connectivity=8)
        boxes.append([]), confs.append([]), components.append([])
        for label in range(1, count):  # 0 is the background
            x, y, w, h, area = stats[label]
            if area < minimum_area:
                continue
            inside = labels == label
            mask = np.zeros((H, W), np.float32)
            mask[inside] = 1
            boxes[-1].append((x, y, x + w, y + h))
            confs[-1].append(float(conf_np[i, 0][inside].mean()))
            components[-1].append(_tensors(mask))
    return boxes, confs, components


def scale_images(images, new_h, new_w, mode="bilinear", align_corners=False):
    """Maps (B, nP, H, W) resized to (B, nP, new_h, new_w) by torch's interpolate."""
    (images,), given_numpy = _torch_args("scale_images", images)
    B, nP, H, W = images.shape
    out = _torch.torch.nn.functional.interpolate(images.reshape(B * nP, 1, H, W), size=(new_h, new_w),
                                                 mode=mode, align_corners=align_corners)
    return _back(out.reshape(B, nP, new_h, new_w), given_numpy)
