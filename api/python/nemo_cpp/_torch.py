"""torch where it is installed, for the official-shaped modules (nemo_cpp.model, .utils,
.visualization): what they return is torch tensors, as nemolib's, when torch imports, and
numpy arrays when it does not. The core nemo_cpp never imports this module.

The engine runs on the CPU. A device other than the CPU (an official script's
torch.device("cuda:0") on a machine with a GPU) is accepted: results are moved there, and
one log line says that the work itself ran on the CPU."""
import logging

import numpy as np

try:
    import torch
except ImportError:  # numpy out, and the torch-only helpers say what is missing
    torch = None

log = logging.getLogger("nemo_cpp")
_told_device = False


def need_torch(what):
    """torch, or ImportError naming `what` that needs it."""
    if torch is None:
        raise ImportError(f"{what} needs torch (Debian: apt-get install python3-torch)")
    return torch


def device_of(device):
    """None for the CPU (or no device), else the torch.device results go to."""
    if device is None or str(device) == "cpu":
        return None
    global _told_device
    if not _told_device:
        log.warning("nemo_cpp runs on the CPU; results are moved to %s", device)
        _told_device = True
    return need_torch(f"device {device}").device(device)


def is_tensor(x):
    return torch is not None and isinstance(x, torch.Tensor)


def numpy(x):
    """An array of a tensor (detached, on the CPU) or of anything np.asarray takes."""
    if is_tensor(x):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def tensors(x, device=None):
    """numpy arrays -> torch tensors (sharing their memory; on `device` if one is given),
    through dicts, lists and tuples; without torch x as it is."""
    if torch is None:
        return x
    if isinstance(x, np.ndarray):
        t = torch.from_numpy(x)
        return t if device is None else t.to(device)
    if isinstance(x, dict):
        return {k: tensors(v, device) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(tensors(v, device) for v in x)
    return x
