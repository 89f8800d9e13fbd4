"""Reads PyTorch files (torch.save: the zip format of torch >= 1.6 with torch 2.x's extra
records, and the legacy format before it) without torch and without running anything a file
names.

A pickle can call any function it names; torch.load(weights_only=False) lets it. Here a file
is first scanned opcode by opcode (pickletools, which executes nothing): every global it
names must be in ALLOWED, or in a Lightning / argparse module (an inert Placeholder), or the
file is refused, naming the global and where it sits (`hyper_parameters.evil`), before
anything is unpickled. The unpickler then resolves names only through the same table, each
to an implementation in this module, never by import. What comes back is plain Python data,
Tensor objects (numpy views of the storages), Placeholders and OmegaConf records
(omegaconf_plain() turns those into dicts and lists).

    obj, placeholders = load(path)   # raises Refused (a global or argument not allowed)
                                     # or ReadError (not a readable PyTorch file)
"""
import builtins
import collections
import pickle
import pickletools
import struct
import zipfile

import numpy as np


class ReadError(Exception):
    """The file is not a PyTorch file this reader understands. `detail` says why; str() is
    the file's path and the detail."""
    path = None

    @property
    def detail(self):
        return self.args[0]

    def __str__(self):
        return f"{self.path}: {self.detail}" if self.path else self.detail


class Refused(ReadError):
    """The file names something that would run code, or gives a rebuild function arguments
    that are not a tensor."""


class _Inert:
    """Base of the objects a pickle can reach here: a BUILD (__setstate__) on them is refused,
    so a file cannot change them."""
    __slots__ = ()

    def __setstate__(self, state):
        raise Refused(f"the file sets the state of {self!r}")


# --- tensors -----------------------------------------------------------------------------

# torch's typed storage classes (what data.pkl names): tensor dtype and numpy element type
# (bfloat16 kept as its uint16 bit patterns).
STORAGES = {
    "FloatStorage": ("float32", "f4"), "DoubleStorage": ("float64", "f8"),
    "HalfStorage": ("float16", "f2"), "BFloat16Storage": ("bfloat16", "u2"),
    "LongStorage": ("int64", "i8"), "IntStorage": ("int32", "i4"), "ShortStorage": ("int16", "i2"),
    "CharStorage": ("int8", "i1"), "ByteStorage": ("uint8", "u1"), "BoolStorage": ("bool", "b1"),
}


class StorageType(_Inert):
    __slots__ = ("name", "dtype", "np")

    def __init__(self, name):
        self.name, (self.dtype, self.np) = name, STORAGES[name]

    def __repr__(self):
        return f"torch.{self.name}"


class Storage(_Inert):
    """A storage of `numel` elements; `array`, a 1-D numpy array in native byte order, once
    read (the legacy format stores the data after the objects)."""
    __slots__ = ("dtype", "numel", "array")

    def __init__(self, dtype, numel, array=None):
        self.dtype, self.numel, self.array = dtype, numel, array

    def __repr__(self):
        return f"<{self.dtype} storage of {self.numel}>"


class Tensor(_Inert):
    """A tensor as the file stores it: `dtype` (torch's name: float32, bfloat16, ...), shape,
    stride and offset in elements into `storage`. array() is the numpy view (bfloat16 as
    uint16 bit patterns); float32() a float32 copy."""
    __slots__ = ("dtype", "storage", "offset", "shape", "stride", "requires_grad")

    def __init__(self, storage, offset, shape, stride, requires_grad):
        self.dtype, self.storage = storage.dtype, storage
        self.offset, self.shape, self.stride = offset, shape, stride
        self.requires_grad = requires_grad

    def array(self):
        a = self.storage.array
        return np.lib.stride_tricks.as_strided(a[self.offset:], self.shape,
                                               [s * a.itemsize for s in self.stride])

    def float32(self):
        a = self.array()
        if self.dtype == "bfloat16":
            return (a.astype(np.uint32) << 16).view(np.float32)
        return a.astype(np.float32)

    def __repr__(self):
        return f"<{self.dtype} tensor {list(self.shape)}>"


def _ints(v, what):
    if not isinstance(v, tuple) or not all(type(i) is int and i >= 0 for i in v):
        raise ValueError(f"{what} {v!r} is not a tuple of non-negative integers")
    return v


def _rebuild_tensor_v2(storage, offset, size, stride, requires_grad, backward_hooks, metadata=None):
    if not isinstance(storage, Storage):
        raise ValueError(f"storage {storage!r} is not a storage of the file")
    if type(offset) is not int or offset < 0:
        raise ValueError(f"storage offset {offset!r}")
    size, stride = _ints(size, "size"), _ints(stride, "stride")
    if len(size) != len(stride):
        raise ValueError(f"size {size} and stride {stride} differ in length")
    if not 0 in size and offset + sum((n - 1) * s for n, s in zip(size, stride)) >= storage.numel:
        raise ValueError(f"size {size}, stride {stride} and offset {offset} reach past the "
                         f"storage's {storage.numel} elements")
    if type(requires_grad) is not bool or backward_hooks or metadata not in (None, {}):
        raise ValueError("requires_grad, backward hooks or metadata of an unexpected kind")
    return Tensor(storage, offset, size, stride, requires_grad)


def _rebuild_parameter(data, requires_grad, backward_hooks, state=None):
    if not isinstance(data, Tensor) or type(requires_grad) is not bool or backward_hooks:
        raise ValueError("not a tensor, or hooks")
    if state is not None and not isinstance(state, dict):
        raise ValueError(f"parameter state {state!r}")
    data.requires_grad = requires_grad
    return data


class _TensorType(_Inert):
    __slots__ = ("name",)

    def __init__(self, name):
        self.name = name

    def __repr__(self):
        return self.name


TENSOR_TYPES = (_TensorType("torch.Tensor"), _TensorType("torch.nn.parameter.Parameter"))


def _rebuild_from_type_v2(func, new_type, args, state):
    if not (isinstance(func, Function) and func.impl in (_rebuild_tensor_v2, _rebuild_parameter)):
        raise ValueError(f"rebuild function {func!r}")
    if new_type not in TENSOR_TYPES or not isinstance(args, tuple) or not isinstance(state, dict):
        raise ValueError(f"tensor type {new_type!r}, arguments or state of an unexpected kind")
    return func.impl(*args)


# --- plain data --------------------------------------------------------------------------

def _bytes(text="", encoding="latin1"):
    """_codecs.encode, which pickle protocol 2 uses to rebuild bytes (and bytes() for empty
    ones): only latin-1 text."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise ValueError(f"bytes from {type(text).__name__} in encoding {encoding!r}")
    return text.encode("latin-1")


def _collection(kind):
    def make(items=()):
        if not isinstance(items, (list, tuple, dict, set, frozenset)):
            raise ValueError(f"{kind.__name__} of a {type(items).__name__}")
        return kind(items)
    return make


def _defaultdict(factory=None, items=()):
    """A defaultdict is kept as the dict it holds: nothing here calls its factory."""
    if not (factory is None or factory in PLAIN_TYPES.values()):
        raise ValueError(f"default factory {factory!r}")
    return dict(items)


def _numpy_dtype(name, align=False, copy=True):
    if name not in NUMPY_SCALARS:
        raise ValueError(f"numpy dtype {name!r}")
    return _NumpyDtype(name)


class _NumpyDtype:
    """numpy.dtype as a pickled scalar names it; its BUILD state (byte order, flags) is
    checked, not applied."""
    __slots__ = ("name", "order")

    def __init__(self, name):
        self.name, self.order = name, "<"

    def __setstate__(self, state):
        if not (isinstance(state, tuple) and len(state) >= 2 and state[1] in ("<", ">", "|", "=")):
            raise Refused(f"numpy dtype state {state!r}")
        self.order = "<" if state[1] in ("|", "=") else state[1]


NUMPY_SCALARS = {"f8", "f4", "f2", "i8", "i4", "i2", "i1", "u8", "u4", "u2", "u1", "b1"}


def _numpy_scalar(dtype, data):
    if not isinstance(dtype, _NumpyDtype) or not isinstance(data, bytes):
        raise ValueError("numpy scalar of an unexpected kind")
    t = np.dtype(dtype.order + dtype.name)
    if len(data) != t.itemsize:
        raise ValueError(f"numpy scalar of {len(data)} bytes")
    return np.frombuffer(data, t)[0].item()


# Types a pickle may name as values (OmegaConf's metadata names its key and element types)
# and call (protocol 2 rebuilds sets with set([...])): builtins, harmless to call.
PLAIN_TYPES = {n: getattr(builtins, n)
               for n in ("dict", "list", "tuple", "set", "frozenset", "str", "int", "float", "bool")}


class Function(_Inert):
    """An allowed global that is called while unpickling: `impl`, one of this module's
    functions. A ValueError from it (arguments that are not what torch writes) becomes
    Refused naming the global and where it sits."""
    __slots__ = ("name", "impl", "reader")

    def __init__(self, name, impl, reader):
        self.name, self.impl, self.reader = name, impl, reader

    def __call__(self, *args):
        where = self.reader.next_call_site(self.name)
        try:
            return self.impl(*args)
        except (ValueError, TypeError) as e:
            raise Refused(f"{self.name} called with arguments that are not what torch writes "
                          f"({e}) in {where}") from None

    def __repr__(self):
        return self.name


FUNCTIONS = {
    "torch._utils._rebuild_tensor_v2": _rebuild_tensor_v2,
    "torch._utils._rebuild_parameter": _rebuild_parameter,
    "torch._utils._rebuild_parameter_with_state": _rebuild_parameter,
    "torch._tensor._rebuild_from_type_v2": _rebuild_from_type_v2,
    "torch.Size": _collection(tuple),
    "collections.OrderedDict": _collection(collections.OrderedDict),
    "collections.Counter": _collection(dict),
    "collections.defaultdict": _defaultdict,
    "_codecs.encode": _bytes,
    "builtins.bytes": _bytes,
    "numpy.dtype": _numpy_dtype,
    "numpy.core.multiarray.scalar": _numpy_scalar,
    "numpy._core.multiarray.scalar": _numpy_scalar,
}
for _n in ("set", "frozenset"):
    FUNCTIONS["builtins." + _n] = _collection(PLAIN_TYPES[_n])


class _Any(_Inert):
    def __repr__(self):
        return "typing.Any"


VALUES = {"typing.Any": _Any()}
VALUES.update(("builtins." + n, t) for n, t in PLAIN_TYPES.items() if n not in ("set", "frozenset"))
VALUES.update(("torch." + n, StorageType(n)) for n in STORAGES)
VALUES.update((t.name, t) for t in TENSOR_TYPES)


# --- placeholders ------------------------------------------------------------------------

class Placeholder(dict):
    """Stands in for a Lightning class (AttributeDict and friends) or argparse.Namespace: a
    dict (so a dict subclass keeps its items) that only stores what the file gives it --
    call arguments in `args`, BUILD state in `state`, appended items in `appended`."""
    global_name, args, state = "", (), None

    def __init__(self, *args):
        self.args = args

    def __setstate__(self, state):
        self.state = state

    def append(self, item):
        self.__dict__.setdefault("appended", []).append(item)

    def extend(self, items):
        for i in items:
            self.append(i)

    def __repr__(self):
        return f"<{self.global_name}>"


class OmegaConfObject(Placeholder):
    """An OmegaConf container or node (DictConfig, ListConfig, AnyNode, metadata) as data:
    its pickled __dict__ in `state`."""


PLACEHOLDER_PACKAGES = ("pytorch_lightning", "lightning", "lightning_fabric")
OMEGACONF = {"omegaconf.dictconfig.DictConfig", "omegaconf.listconfig.ListConfig",
             "omegaconf.base.ContainerMetadata", "omegaconf.base.Metadata"}
OMEGACONF.update("omegaconf.nodes." + n for n in (
    "AnyNode", "StringNode", "IntegerNode", "FloatNode", "BooleanNode", "BytesNode", "UnionNode"))


def _alias(module, name):
    """Python 2 names protocol 2 writes for builtins."""
    module = {"__builtin__": "builtins", "copy_reg": "copyreg"}.get(module, module)
    name = {"long": "int", "unicode": "str"}.get(name, name) if module == "builtins" else name
    return f"{module}.{name}"


def allowed(full):
    """Why a global may be named: 'function', 'value', 'placeholder', or None."""
    if full in FUNCTIONS:
        return "function"
    if full in VALUES:
        return "value"
    if full in OMEGACONF or full == "argparse.Namespace" or full.split(".")[0] in PLACEHOLDER_PACKAGES:
        return "placeholder"
    return None


def omegaconf_plain(obj):
    """The dicts, lists and values an OmegaConf record holds (interpolations stay strings,
    to be resolved by omegaconf from this plain data)."""
    if isinstance(obj, OmegaConfObject):
        state = getattr(obj, "state", None)
        if not isinstance(state, dict) or not ("_content" in state or "_val" in state):
            raise ReadError(f"{obj.global_name} without its content")
        return omegaconf_plain(state["_content"] if "_content" in state else state["_val"])
    if isinstance(obj, dict) and not isinstance(obj, Placeholder):
        return {k: omegaconf_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [omegaconf_plain(v) for v in obj]
    return obj


# --- the scan: every global named, and where ---------------------------------------------

class _Node:
    """An object of the scanned pickle: how it is reached from its first container."""
    __slots__ = ("parent", "label", "value", "items")

    def __init__(self, value=None):
        self.parent, self.label, self.value, self.items = None, None, value, 0

    def attach(self, parent, label=None):
        if self.parent is None and self is not parent:
            self.parent, self.label = parent, label

    def path(self):
        parts, n, seen = [], self, set()
        while n is not None and id(n) not in seen:
            seen.add(id(n))
            if n.label is not None:
                parts.append(n.label)
            n = n.parent
        text = "".join(reversed(parts)).lstrip(".")
        return text or "the top level"


def _key_label(key):
    return "." + key if isinstance(key, str) and key.isidentifier() else f"[{key!r}]"


_STRINGS = {"STRING", "BINSTRING", "SHORT_BINSTRING", "UNICODE", "BINUNICODE",
            "SHORT_BINUNICODE", "BINUNICODE8"}
_CALLS = {"REDUCE", "OBJ", "INST", "NEWOBJ", "NEWOBJ_EX"}


def scan(data, where):
    """Scans one pickle (bytes or a file positioned at it) without executing it: returns, per
    allowed function name, where each of its calls sits (in call order). Raises Refused at
    the first global not allowed, naming where it sits in the object the pickle builds."""
    stack, marks, memo, bad, calls = [], [], {}, [], {}

    def pop_to_mark():
        i = marks.pop()
        items = stack[i:]
        del stack[i:]
        return items

    try:
        for op, arg, _ in pickletools.genops(data):
            name = op.name
            if name.startswith("EXT"):
                raise Refused(f"{where} names a global through the extension registry")
            if name in ("GET", "BINGET", "LONG_BINGET"):
                stack.append(memo.get(arg) or _Node())
                continue
            if name in ("PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"):
                memo[len(memo) if name == "MEMOIZE" else arg] = stack[-1]
                continue
            if name == "MARK":
                marks.append(len(stack))
                continue
            if name == "STOP":
                break
            before = op.stack_before
            if pickletools.markobject in before:
                consumed = pop_to_mark()
                below = [stack.pop() for _ in before[:before.index(pickletools.markobject)]][::-1]
            else:
                consumed = [stack.pop() for _ in before][::-1] if before else []
                below = []
            if name in ("SETITEM", "SETITEMS", "APPEND", "APPENDS", "ADDITEMS", "BUILD"):
                target = (below or consumed)[0]
                rest = consumed if below else consumed[1:]
                if name.startswith("SETITEM"):
                    for k, v in zip(rest[0::2], rest[1::2]):
                        k.attach(target)
                        v.attach(target, _key_label(k.value))
                elif name == "BUILD":
                    for v in rest:
                        v.attach(target)
                else:
                    for v in rest:
                        v.attach(target, f"[{target.items}]")
                        target.items += 1
                stack.append(target)
                continue
            node = _Node(arg if name in _STRINGS or name.endswith("INT") or name.startswith("BININT") else None)
            if name in ("GLOBAL", "INST", "STACK_GLOBAL"):
                if name == "STACK_GLOBAL":
                    mod, nm = (below + consumed)[-2:]
                    if not (isinstance(mod.value, str) and isinstance(nm.value, str)):
                        raise Refused(f"{where} names a global by computed strings")
                    full = _alias(mod.value, nm.value)
                else:
                    full = _alias(*arg.split(" ", 1))
                node.value = ("global", full)
                if allowed(full) is None:
                    bad.append((node, full))
            for v in below + consumed:
                v.attach(node)
            if name in _CALLS:
                func = (below + consumed)[0] if name != "INST" else node
                if isinstance(func.value, tuple) and func.value[0] == "global":
                    calls.setdefault(func.value[1], []).append(node)
            for _ in op.stack_after:
                stack.append(node)
    except (IndexError, ValueError, TypeError, pickle.UnpicklingError) as e:
        raise ReadError(f"{where} is not a valid pickle ({type(e).__name__}: {e})") from None
    if bad:
        node, full = bad[0]
        raise Refused(f"{where} names {full} at {node.path()}: only tensors and plain data are "
                      "rebuilt, and nothing in the file was run")
    return {k: [n.path() for n in v] for k, v in calls.items()}


# --- reading -----------------------------------------------------------------------------

class _Unpickler(pickle.Unpickler):
    """Resolves globals only through this module's tables; persistent ids only as storages."""

    def __init__(self, file, reader, storage):
        super().__init__(file, encoding="utf-8")
        self.reader, self.storage = reader, storage

    def find_class(self, module, name):
        full = _alias(module, name)
        kind = allowed(full)
        if kind == "function":
            return Function(full, FUNCTIONS[full], self.reader)
        if kind == "value":
            return VALUES[full]
        if kind == "placeholder":
            base = OmegaConfObject if full in OMEGACONF else Placeholder
            if full not in OMEGACONF:
                self.reader.placeholders.add(full)
            return type(full, (base,), {"global_name": full})
        raise Refused(f"{self.reader.where} names {full}")  # scan() refuses it first

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and pid and pid[0] == "storage"):
            raise Refused(f"{self.reader.where} holds a persistent object {str(pid)[:80]!r} "
                          "that is not a storage (a pickled module, say)")
        return self.storage(pid[1:])


class _Reader:
    def __init__(self):
        self.placeholders, self.calls, self.where = set(), {}, ""

    def next_call_site(self, name):
        sites = self.calls.get(name)
        return f"{self.where} at {sites.pop(0) if sites else 'a place the scan did not see'}"

    def unpickle(self, data, where, storage=None):
        """Scans the pickle `data` (bytes), then loads it."""
        import io
        self.where = where
        self.calls = {k: list(v) for k, v in scan(data, where).items()}
        if storage is None:
            def storage(pid):
                raise Refused(f"{where} holds a persistent object where none belongs")
        try:
            return _Unpickler(io.BytesIO(data), self, storage).load()
        except ReadError:
            raise
        except Exception as e:  # the C unpickler's many kinds, on a damaged pickle
            raise ReadError(f"{where} is not a valid pickle ({type(e).__name__}: {e})") from None


def _storage_id(pid, where):
    """(storage type, key, numel, view) of a persistent id, checked."""
    if len(pid) == 4:
        (stype, key, _location, numel), view = pid, None
    elif len(pid) == 5:
        stype, key, _location, numel, view = pid
    else:
        raise Refused(f"{where} holds a storage id {pid!r} of an unexpected form")
    if not isinstance(stype, StorageType) or not isinstance(key, str) or type(numel) is not int or numel < 0:
        raise Refused(f"{where} holds a storage id {pid!r} of an unexpected form")
    return stype, key, numel, view


def _array(data, stype, order):
    a = np.frombuffer(bytearray(data), np.dtype(order + stype.np))
    return a.astype(a.dtype.newbyteorder("=")) if a.dtype.byteorder not in ("=", "|") else a


def _load_zip(reader, z):
    names = z.namelist()
    pkl = [n for n in names if n.count("/") == 1 and n.endswith("/data.pkl")]
    if len(pkl) != 1:
        raise ReadError("a zip archive without one data.pkl (not a torch.save file)")
    where = pkl[0]
    prefix = where[:-len("data.pkl")]
    order = "<"
    if prefix + "byteorder" in names:
        b = z.read(prefix + "byteorder")
        if b not in (b"little", b"big"):
            raise ReadError(f"byteorder record {b[:20]!r}")
        order = "<" if b == b"little" else ">"
    storages = {}

    def storage(pid):
        stype, key, numel, view = _storage_id(pid, where)
        if view is not None:
            raise Refused(f"{where} holds a storage view {view!r}, which the zip format has none of")
        if key not in storages:
            rec = f"{prefix}data/{key}"
            try:
                info = z.getinfo(rec)
            except KeyError:
                raise ReadError(f"the record {rec} is missing") from None
            want = numel * np.dtype(stype.np).itemsize
            if info.file_size != want:
                raise ReadError(f"the record {rec} holds {info.file_size} bytes, "
                                f"its storage {want}")
            storages[key] = Storage(stype.dtype, numel, _array(z.read(rec), stype, order))
        s = storages[key]
        if s.dtype != stype.dtype:
            raise ReadError(f"storage {key} read as {s.dtype} and {stype.dtype}")
        return s

    return reader.unpickle(z.read(where), where, storage)


LEGACY_MAGIC = 0x1950a86a20f9469cfc6c


def _next_pickle(f, what):
    start = f.tell()
    try:
        for op, _, _ in pickletools.genops(f):
            pass
    except Exception as e:
        raise ReadError(f"not a PyTorch file ({what}: {type(e).__name__}: {e})") from None
    end = f.tell()
    f.seek(start)
    return f.read(end - start)


def _load_legacy(reader, f):
    head = [reader.unpickle(_next_pickle(f, w), f"the {w} pickle")
            for w in ("magic number", "protocol version", "system info")]
    if head[0] != LEGACY_MAGIC or head[1] != 1001 or not isinstance(head[2], dict):
        raise ReadError("not a PyTorch file (no torch.save header)")
    order = "<" if head[2].get("little_endian", True) else ">"
    where = "the objects pickle"
    # The storages' data follows the pickle: Storage objects now, their arrays once read.
    roots, views = {}, {}

    def storage(pid):
        stype, key, numel, view = _storage_id(pid, where)
        root = roots.setdefault(key, (stype, Storage(stype.dtype, numel)))
        if root[0].dtype != stype.dtype or root[1].numel != numel:
            raise ReadError(f"storage {key} named with two types or sizes")
        if view is None:
            return root[1]
        if not (isinstance(view, tuple) and len(view) == 3 and isinstance(view[0], str)
                and all(type(v) is int and v >= 0 for v in view[1:]) and view[1] + view[2] <= numel):
            raise Refused(f"storage view {view!r} outside its storage")
        view_key, offset, size = view
        if view_key not in views:
            views[view_key] = (Storage(stype.dtype, size), key, offset)
        return views[view_key][0]

    obj = reader.unpickle(_next_pickle(f, "objects"), where, storage)
    keys = reader.unpickle(_next_pickle(f, "storage keys"), "the storage keys pickle")
    if not isinstance(keys, list) or sorted(keys) != sorted(roots):
        raise ReadError(f"its storage list does not match the storages it uses")
    for key in keys:
        stype, s = roots[key]
        head = f.read(8)
        if len(head) != 8 or struct.unpack(order + "q", head)[0] != s.numel:
            raise ReadError(f"storage {key} is truncated or of another size")
        n = s.numel * np.dtype(stype.np).itemsize
        raw = f.read(n)
        if len(raw) != n:
            raise ReadError(f"storage {key} is truncated")
        s.array = _array(raw, stype, order)
    for s, key, offset in views.values():
        s.array = roots[key][1].array[offset:offset + s.numel]
    return obj


def load(path):
    """The object a torch.save file holds, read as described at the top; and the names of
    the classes read as Placeholders (sorted)."""
    reader = _Reader()
    try:
        with open(path, "rb") as f:
            if zipfile.is_zipfile(f):
                f.seek(0)
                with zipfile.ZipFile(f) as z:
                    obj = _load_zip(reader, z)
            else:
                f.seek(0)
                obj = _load_legacy(reader, f)
    except (zipfile.BadZipFile, EOFError, struct.error, OSError) as e:
        err = ReadError(f"not a readable PyTorch file ({type(e).__name__}: {e})")
        err.path = path
        raise err from None
    except ReadError as e:
        e.path = path
        raise
    return obj, sorted(reader.placeholders)
