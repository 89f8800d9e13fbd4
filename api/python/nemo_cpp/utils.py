"""nemolib.utils' names for the loaders and NeMO files: `from nemo_cpp.utils import
load_images, save_nemo`, so that an official script runs with `nemolib` replaced by
`nemo_cpp` in its imports (its nemolib.visualization helpers are not here)."""
from . import center_crop, image_to_tensor, load_image, load_images, load_nemo, save_nemo

__all__ = ["center_crop", "image_to_tensor", "load_image", "load_images", "load_nemo", "save_nemo"]
