"""The official checkpoint (checkpoint.pth / .ckpt: torch.save of a Lightning dict) as the
engine's weights file, converted in process by the converter (weights/convert_checkpoint.py:
the safe unpickler reads it, nothing the file names runs) and cached, so that
nemo_cpp.model.Model.from_checkpoint takes the file the official scripts are given.

The cache is the packing cache's directory ($NEMO_CACHE_DIR, else $XDG_CACHE_HOME/nemo-cpp,
else ~/.cache/nemo-cpp; NEMO_CACHE_DIR=off: none, the file is converted again at every load):
one converted file per checkpoint, named by a digest of the checkpoint's bytes (so a moved
file finds its copy; hashing the published 843 MB checkpoint takes about a second), written
atomically. The first conversion says so in one log line (logger "nemo_cpp").
"""
import contextlib
import hashlib
import os
import shutil
import tempfile
import zipfile

from . import _torch

_VERSION = b"nemo-cpp-convert-1\0"  # in the digest: a changed converter converts again
_LEGACY_TORCH = b"\x80\x02\x8a\x0a"  # torch.save's legacy format: a pickled long magic number


def cache_directory():
    """Where converted checkpoints are kept, or None (NEMO_CACHE_DIR=off, no home)."""
    d = os.environ.get("NEMO_CACHE_DIR")
    if d:
        return None if d == "off" else d
    base = os.environ.get("XDG_CACHE_HOME") or (
        os.path.join(os.environ["HOME"], ".cache") if os.environ.get("HOME") else None)
    return os.path.join(base, "nemo-cpp") if base else None


def _is_torch_file(path):
    try:
        with open(path, "rb") as f:
            head = f.read(4)
        return head == _LEGACY_TORCH or zipfile.is_zipfile(path)
    except OSError:
        return False  # the engine names what is wrong with it


def _digest(path):
    h = hashlib.blake2b(_VERSION, digest_size=8)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _convert(ckpt, out, name):
    """Converts `ckpt` (a path, or a checkpoint dict) into the weights file `out`."""
    _torch.need_torch("converting the official checkpoint")
    from . import _convert_checkpoint as C

    try:
        obj = ckpt if isinstance(ckpt, dict) else C.load_file(ckpt)[0]
        if not isinstance(obj, dict) or "state_dict" not in obj:
            raise OSError(f"{name}: not a checkpoint (a dict with state_dict and hyper_parameters)")
        C.convert_checkpoint(obj, out, "f32")
    except C.ConvertError as e:
        raise OSError(f"{name}: {' '.join(str(e).split())}") from None


@contextlib.contextmanager
def weights_file(ckpt):
    """The path of a weights file the engine loads for `ckpt`: our safetensors file as it
    is; an official checkpoint (or its dict) converted, from the cache when it is there."""
    if not isinstance(ckpt, dict):
        path = os.fspath(ckpt)
        if not _is_torch_file(path):
            yield path
            return
        cache = cache_directory()
        if cache:
            target = os.path.join(cache, f"{_digest(path)}.converted.safetensors")
            if not os.path.isfile(target):
                os.makedirs(cache, exist_ok=True)
                _convert(path, target, path)
                _torch.log.warning("nemo-cpp: converted %s to the engine's weights, once: %s "
                                   "(NEMO_CACHE_DIR=off: no cache)", path, target)
            yield target
            return
    tmp = tempfile.mkdtemp(prefix="nemo-cpp-convert-")
    try:
        target = os.path.join(tmp, "model.safetensors")
        _convert(ckpt, target, "the checkpoint dict" if isinstance(ckpt, dict) else path)
        yield target
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def checkpoint_weights(path):
    """The cached weights file of an official checkpoint (converted now if it is not in the
    cache; the path as it is for our safetensors files), for nemo_cpp.Model.from_checkpoint
    or the nemo command. Needs the cache (NEMO_CACHE_DIR not off)."""
    if cache_directory() is None:
        raise OSError("checkpoint_weights: no cache directory (NEMO_CACHE_DIR=off); convert with "
                      "weights/convert_checkpoint.py")
    with weights_file(path) as target:
        return target
