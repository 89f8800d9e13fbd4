"""NeMO.pt: the official NeMO file, torch.save of a dict, in torch's zip format (torch >= 1.6),
written and read without torch.

The format, as torch.save writes it and torch.load reads it: an uncompressed zip archive
whose records sit under one folder (`archive/`): `data.pkl`, a pickle (protocol 2) of the
object in which every tensor is `torch._utils._rebuild_tensor_v2(storage, offset, size,
stride, requires_grad, OrderedDict())` and every storage a persistent id
`("storage", torch.<Type>Storage, key, "cpu", numel)`; the storage bytes in
`data/<key>` (little-endian, each record's data 64-byte aligned as torch aligns them);
`byteorder` ("little") and `version` ("3"). The pickle is written opcode by opcode here
(the standard pickler would import torch to name its functions), so saving needs no torch.

Reading goes through the converter's safe unpickler (weights/safe_pickle.py): only tensors
and plain data are rebuilt, nothing a file names is run.
"""
import struct
import zipfile

import numpy as np

from ._atomic_write import write_atomically

# numpy dtype -> torch's storage class (what torch.save names for a tensor of it).
_STORAGES = {np.dtype(k): v for k, v in {
    "f4": "FloatStorage", "f8": "DoubleStorage", "f2": "HalfStorage", "i8": "LongStorage",
    "i4": "IntStorage", "i2": "ShortStorage", "i1": "CharStorage", "u1": "ByteStorage",
    "b1": "BoolStorage"}.items()}
_ALIGN = 64  # torch's record alignment
_ARCHIVE = "archive"


def _is_tensor(v):
    return isinstance(v, np.ndarray) or (hasattr(v, "detach") and hasattr(v, "numpy"))


class _Pickle:
    """Pickle protocol 2 of plain data, with tensors as torch.save writes them; the arrays
    to store, in key order, in `storages`."""

    def __init__(self):
        self.out = bytearray(b"\x80\x02")  # PROTO 2
        self.storages = []

    def glob(self, module, name):
        self.out += b"c" + module.encode() + b"\n" + name.encode() + b"\n"  # GLOBAL

    def text(self, s):
        b = s.encode("utf-8")
        self.out += b"X" + struct.pack("<I", len(b)) + b  # BINUNICODE

    def tuple(self, items):
        self.out += b"("  # MARK
        for v in items:
            self.value(v)
        self.out += b"t"  # TUPLE

    def value(self, v, where="the NeMO"):
        if v is None:
            self.out += b"N"
        elif isinstance(v, (bool, np.bool_)):
            self.out += b"\x88" if v else b"\x89"  # NEWTRUE / NEWFALSE
        elif isinstance(v, (int, np.integer)):
            v = int(v)
            if -2**31 <= v < 2**31:
                self.out += b"J" + struct.pack("<i", v)  # BININT
            else:  # LONG1: little-endian two's complement
                b = v.to_bytes((v.bit_length() + 8) // 8, "little", signed=True)
                self.out += b"\x8a" + bytes([len(b)]) + b
        elif isinstance(v, (float, np.floating)):
            self.out += b"G" + struct.pack(">d", float(v))  # BINFLOAT
        elif isinstance(v, str):
            self.text(v)
        elif isinstance(v, dict):
            self.out += b"}"  # EMPTY_DICT
            if v:
                self.out += b"("
                for k, x in v.items():
                    if not isinstance(k, (str, int)):
                        raise TypeError(f"{where}: key {k!r} is not a string or an integer")
                    self.value(k)
                    self.value(x, f"{where}[{k!r}]")
                self.out += b"u"  # SETITEMS
        elif isinstance(v, list):
            self.out += b"]"  # EMPTY_LIST
            if v:
                self.out += b"("
                for i, x in enumerate(v):
                    self.value(x, f"{where}[{i}]")
                self.out += b"e"  # APPENDS
        elif isinstance(v, tuple):
            self.tuple(v)
        elif _is_tensor(v):
            self.tensor(v, where)
        else:
            raise TypeError(f"{where} is of type {type(v).__name__}: a NeMO.pt holds tensors, "
                            "numbers, strings, None, lists and dicts")

    def tensor(self, v, where):
        a = np.ascontiguousarray(v.detach().cpu().numpy() if not isinstance(v, np.ndarray) else v)
        if a.dtype not in _STORAGES:
            raise TypeError(f"{where}: dtype {a.dtype} has no torch storage type")
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        key = str(len(self.storages))
        self.storages.append(a)
        strides = tuple(s // a.itemsize for s in a.strides)
        self.glob("torch._utils", "_rebuild_tensor_v2")
        self.out += b"("
        self.out += b"("  # the persistent id
        self.text("storage")
        self.glob("torch", _STORAGES[a.dtype])
        self.text(key)
        self.text("cpu")
        self.value(a.size)
        self.out += b"tQ"  # TUPLE, BINPERSID
        self.value(0)  # storage offset
        self.tuple(a.shape)
        self.tuple(strides)
        self.out += b"\x89"  # requires_grad False
        self.glob("collections", "OrderedDict")
        self.out += b")R"  # OrderedDict(): no backward hooks
        self.out += b"tR"

    def bytes(self):
        return bytes(self.out + b".")  # STOP


def _record(z, f, name, data):
    """Adds `data` as the stored record `name`, its data 64-byte aligned (padding in the
    local header's extra field, as torch pads)."""
    info = zipfile.ZipInfo(f"{_ARCHIVE}/{name}", date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_STORED
    start = f.tell() + 30 + len(info.filename.encode()) + 4  # local header, name, extra head
    pad = (-start) % _ALIGN
    info.extra = struct.pack("<HH", 0x4246, pad) + b"Z" * pad
    z.writestr(info, data)


def save(nemo, path):
    """Writes the dict `nemo` (arrays or torch tensors and plain values) as a torch.save
    file at `path`, atomically (a temporary file next to it, then renamed)."""
    if not isinstance(nemo, dict):
        raise TypeError(f"save_nemo: a dict expected, got a {type(nemo).__name__}")
    p = _Pickle()
    p.value(nemo)
    data = p.bytes()

    def write(f):
        with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as z:
            _record(z, f, "data.pkl", data)
            _record(z, f, "byteorder", b"little")
            for key, a in enumerate(p.storages):
                _record(z, f, f"data/{key}", a.tobytes())
            _record(z, f, "version", b"3\n")

    write_atomically(path, ".pt", write)


def _plain(v, where):
    """What safe_pickle rebuilt, as numpy arrays in their own dtype (bfloat16, which numpy
    lacks, as float32) and plain values."""
    from . import _safe_pickle

    if isinstance(v, _safe_pickle.Tensor):
        return np.array(v.float32() if v.dtype == "bfloat16" else v.array())
    if isinstance(v, dict):
        return {k: _plain(x, f"{where}[{k!r}]") for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return type(v)(_plain(x, f"{where}[{i}]") for i, x in enumerate(v))
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    raise OSError(f"{where} is a {type(v).__name__}, not data a NeMO holds")


def load(path):
    """The object a torch.save file holds (a NeMO.pt: its dict), tensors as numpy arrays;
    OSError naming the file if it is not a readable PyTorch file or names code to run."""
    from . import _safe_pickle

    try:
        obj, _ = _safe_pickle.load(path)
    except _safe_pickle.ReadError as e:  # Refused too
        raise OSError(f"{path}: {e.detail}") from None
    return _plain(obj, path)
