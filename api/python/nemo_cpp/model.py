"""nemolib.model's name for the Model: `from nemo_cpp.model import Model`."""
from . import Model

__all__ = ["Model"]
