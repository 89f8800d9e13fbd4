"""Minimal safetensors reader/writer in pure Python (json header + raw little-endian data).

Layout: 8-byte little-endian header length N, N bytes of JSON
{name: {"dtype", "shape", "data_offsets": [begin, end]}, "__metadata__": {str: str}},
then the data area. The writer sorts nothing: tensors are laid out in the order given,
the header keys are emitted in that order too, so output is byte-for-byte deterministic.
Supported dtypes: F32, F16, BF16 (BF16 is produced by round-to-nearest-even from float32).
"""
import json
import os
import struct

import numpy as np
import torch

if __package__:  # nemo_cpp's copy (_safetensors_io), beside its copy of atomic_write
    from ._atomic_write import write_atomically
else:
    from atomic_write import write_atomically

_ITEM = {"F32": 4, "F16": 2, "BF16": 2}


def _to_bytes(t, dtype):
    t = t.detach().cpu().contiguous()
    if dtype == "F32":
        a = t.to(torch.float32).numpy().astype("<f4")
    elif dtype == "F16":
        a = t.to(torch.float16).numpy().astype("<f2")
    elif dtype == "BF16":
        # torch's float32 -> bfloat16 conversion rounds to nearest even; reinterpret as int16.
        a = t.to(torch.float32).to(torch.bfloat16).view(torch.int16).numpy().astype("<i2")
    else:
        raise ValueError(f"unsupported dtype {dtype}")
    return a.tobytes()


def save(path, tensors, metadata=None, dtypes=None):
    """tensors: list of (name, tensor) or dict (insertion order kept).
    dtypes: one dtype string for all, or a dict name -> dtype (default F32).
    Written to a temporary file next to `path`, then renamed into place."""
    items = list(tensors.items()) if isinstance(tensors, dict) else list(tensors)
    header, blobs, offset = {}, [], 0
    for name, t in items:
        if name in header:
            raise ValueError(f"duplicate tensor name {name}")
        dt = dtypes.get(name, "F32") if isinstance(dtypes, dict) else (dtypes or "F32")
        b = _to_bytes(t, dt)
        header[name] = {"dtype": dt, "shape": list(t.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    if metadata:
        for k, v in metadata.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise ValueError("metadata keys and values must be strings")
        header["__metadata__"] = dict(metadata)
    hb = json.dumps(header, separators=(",", ":")).encode("utf-8")
    hb += b" " * ((-len(hb)) % 8)  # pad so the data area is 8-byte aligned

    def write(f):
        f.write(struct.pack("<Q", len(hb)))
        f.write(hb)
        for b in blobs:
            f.write(b)

    write_atomically(path, ".safetensors", write)


def read_header(path):
    with open(path, "rb") as f:
        raw = f.read(8)
        if len(raw) != 8:
            raise ValueError(f"{path}: too short for a safetensors file")
        (n,) = struct.unpack("<Q", raw)
        size = os.fstat(f.fileno()).st_size
        if n > size - 8:
            raise ValueError(f"{path}: header length {n} exceeds file size {size}")
        header = json.loads(f.read(n).decode("utf-8"))
    return header, 8 + n, size


def load(path):
    """Returns (dict name -> float32 tensor in file order, metadata dict, dict name -> dtype)."""
    header, start, size = read_header(path)
    meta = header.pop("__metadata__", {}) or {}
    with open(path, "rb") as f:
        f.seek(start)
        data = f.read()
    if len(data) != size - start:
        raise ValueError(f"{path}: short read")
    out, dts = {}, {}
    for name, e in sorted(header.items(), key=lambda kv: kv[1]["data_offsets"][0]):
        dt, shape, (b, en) = e["dtype"], e["shape"], e["data_offsets"]
        if dt not in _ITEM:
            raise ValueError(f"{path}: tensor {name}: unsupported dtype {dt}")
        count = int(np.prod(shape)) if shape else 1
        if en - b != count * _ITEM[dt] or en > len(data) or b < 0:
            raise ValueError(f"{path}: tensor {name}: bad data_offsets {b},{en} for shape {shape}")
        buf = data[b:en]
        if dt == "F32":
            a = np.frombuffer(buf, dtype="<f4").astype(np.float32)
        elif dt == "F16":
            a = np.frombuffer(buf, dtype="<f2").astype(np.float32)
        else:
            a = (np.frombuffer(buf, dtype="<u2").astype(np.uint32) << 16).view(np.float32)
        out[name] = torch.from_numpy(a.copy()).reshape(shape)
        dts[name] = dt
    return out, meta, dts
