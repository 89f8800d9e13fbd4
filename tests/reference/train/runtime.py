"""Where and how the training runs: the --device, --amp and --workers options shared by
train.py, pretrain_backbone.py and evaluate.py, and the checkpoints of train.py and
pretrain_backbone.py (docs/training.md, "Running on a GPU").

- resolve_device: 'cpu', 'cuda', 'cuda:N' or 'auto' (cuda when available) -> torch.device;
  a device that is not there ends the program with one line on stderr and exit code 2.
- autocast: bf16 autocast on that device, or nothing (--amp off).
- math_attention: scaled-dot-product attention restricted to the plain math kernel, for the
  encoder's double backward (the fused CUDA kernels of torch >= 2.0 have no second
  derivative); with torch < 2.0 attention is matmul + softmax anyway and this does nothing.
- Checkpoints: model, optimizer (optional), step, RNG states and whatever the caller adds;
  written atomically, read onto any device.
"""
import contextlib
import inspect
import os
import random
import sys

import numpy as np
import torch
import torch.nn.functional as F

AMP = ("off", "bf16")


def fail(msg, code=2):
    """One line on stderr and exit `code` (2, as argparse for bad options), no traceback."""
    print(f"{os.path.basename(sys.argv[0]) or 'python'}: error: {msg}", file=sys.stderr, flush=True)
    raise SystemExit(code)


def resolve_device(name):
    """'cpu' | 'cuda' | 'cuda:N' | 'auto' -> torch.device, or fail() with a one-line reason."""
    name = (name or "cpu").strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or name.startswith("cuda:"):
        index = name[5:]
        if index and not index.isdigit():
            fail(f"--device {name}: expected cpu, cuda, cuda:N or auto")
        if not torch.cuda.is_available():
            fail(f"--device {name}: CUDA is not available here (torch.cuda.is_available() is False; "
                 f"torch {torch.__version__}, built with CUDA {torch.version.cuda}); use --device cpu")
        if index and int(index) >= torch.cuda.device_count():
            fail(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s) here")
        return torch.device(name)
    fail(f"--device {name}: expected cpu, cuda, cuda:N or auto")


def add_device_options(ap, amp=True, workers=True):
    """The shared options; `amp` and `workers` only where the script uses them."""
    ap.add_argument("--device", default="cpu",
                    help="cpu (default), cuda, cuda:N, or auto (cuda if available, else cpu)")
    if amp:
        ap.add_argument("--amp", choices=AMP, default="off",
                        help="bf16: autocast the backbone and decoder forward to bfloat16 (the UDF "
                             "gradient, its double backward and the losses stay float32); default off")
    if workers:
        ap.add_argument("--workers", type=int, default=0,
                        help="data worker processes (0: in the training process). The batch of step k "
                             "depends only on --seed and k, so any worker count gives the same batches")


def autocast(device, amp):
    """bf16 autocast on `device` when amp == 'bf16', else a no-op context."""
    if amp not in AMP:
        raise ValueError(f"amp {amp!r}: expected one of {AMP}")
    if amp == "off":
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def no_autocast(device):
    """Leaves autocast (inside an autocast region) for float32 work."""
    return torch.autocast(device_type=device.type, enabled=False)


def math_attention():
    """Attention through the math kernel only, which is twice differentiable."""
    if not hasattr(F, "scaled_dot_product_attention"):
        return contextlib.nullcontext()  # torch < 2.0: no fused kernels in nn.MultiheadAttention
    try:
        from torch.nn.attention import SDPBackend, sdpa_kernel  # torch >= 2.3
        return sdpa_kernel(SDPBackend.MATH)
    except ImportError:
        fn = torch.backends.cuda.sdp_kernel  # torch 2.0 - 2.2; the flags it knows vary
        return fn(**{k: k == "enable_math" for k in inspect.signature(fn).parameters if k.startswith("enable_")})


def loader(dataset, start, steps, workers, device):
    """Iterates dataset[start], ..., dataset[steps - 1] in order, each item one whole batch,
    made in `workers` processes (0: here). Items must depend only on their index (seeded from
    it), so the batches are the same for every worker count and after a resume."""
    kw = dict(batch_size=None, sampler=range(start, steps), num_workers=workers,
              pin_memory=device.type == "cuda")
    if workers > 0:
        kw.update(prefetch_factor=4, persistent_workers=False, worker_init_fn=_worker_init)
    return torch.utils.data.DataLoader(dataset, **kw)


def _worker_init(worker_id):
    """Per-worker seeds of the global generators, from torch's per-worker seed (itself from
    the loader's base seed). The samplers do not use them (each batch has its own
    SeedSequence), so this only keeps any other random use in a worker deterministic."""
    s = torch.initial_seed() % 2**32
    np.random.seed(s)
    random.seed(s)
    try:
        import cv2
        cv2.setNumThreads(1)  # the workers are the parallelism
    except ImportError:
        pass


def to_device(batch, device):
    """A batch (nested dict/list/tuple of tensors and numbers) moved to `device`."""
    if torch.is_tensor(batch):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


# ---------------------------------------------------------------- checkpoints
def rng_states():
    s = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        s["cuda"] = torch.cuda.get_rng_state_all()
    return s


def set_rng_states(s):
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])
    random.setstate(s["python"])
    if "cuda" in s and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(s["cuda"][:torch.cuda.device_count()])


def save_checkpoint(path, state, opt, step, with_optimizer=True, **extra):
    """A model state dict (copied to the CPU as it is, float32), the optimizer state (unless
    with_optimizer is False: a shipping checkpoint, which resumes with a fresh optimizer),
    step, RNG states, and `extra`. Written to a temporary file, then renamed."""
    c = {"format": "nemo-train-checkpoint", "version": 1, "step": step,
         "model": {k: v.detach().cpu() for k, v in state.items()},
         "rng": rng_states(), **extra}
    if with_optimizer and opt is not None:
        c["opt"] = opt.state_dict()
    tmp = path + ".tmp"
    torch.save(c, tmp)
    os.replace(tmp, path)


def load_checkpoint(path, device):
    """The checkpoint dict, tensors on the CPU (load_state_dict copies them to the device of
    the model; the optimizer moves its state to its parameters' device)."""
    if not os.path.exists(path):
        fail(f"--resume {path}: no such checkpoint")
    c = torch.load(path, map_location="cpu")
    if not isinstance(c, dict) or "model" not in c or "step" not in c:
        fail(f"--resume {path}: not a training checkpoint")
    return c


def strip_optimizer(src, dst):
    """A shipping copy of a checkpoint: everything but the optimizer state."""
    c = torch.load(src, map_location="cpu")
    c.pop("opt", None)
    tmp = dst + ".tmp"
    torch.save(c, tmp)
    os.replace(tmp, dst)


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description="runtime.py strip CKPT OUT: a checkpoint without "
                                 "its optimizer state (about a third of the size)")
    ap.add_argument("cmd", choices=("strip",))
    ap.add_argument("src")
    ap.add_argument("dst")
    a = ap.parse_args()
    strip_optimizer(a.src, a.dst)
    print(f"{a.dst}: {os.path.getsize(a.dst) / 1e6:.1f} MB")
