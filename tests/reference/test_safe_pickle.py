#!/usr/bin/python3
"""weights/safe_pickle.py against torch.load (an independent reader) on what torch.save
writes, and the converter on a table of hostile files: each would create a sentinel file if
anything it names ran; each must be refused in one line naming the global and where it
sits, with no sentinel and no output."""
import collections
import contextlib
import io
import os
import pickle
import sys
import tempfile
import types
import unittest
import zipfile

import numpy as np
import torch
from omegaconf import OmegaConf

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "..", "weights"))
import convert_checkpoint as C  # noqa: E402
import make_golden as G  # noqa: E402
import safe_pickle as S  # noqa: E402
from test_published import MODEL, published_checkpoint, save_as_torch2  # noqa: E402


class Global:
    """Pickled as the global `module.name` itself (GLOBAL opcode), whatever this Python has."""
    def __init__(self, module, name):
        self.module, self.name = module, name

    def __call__(self, *args):
        raise AssertionError("never called while pickling")


class Call:
    """Pickled as a call of `func` on `args` (REDUCE), with BUILD `state` if given."""
    def __init__(self, func, *args, state=None):
        self.func, self.args, self.state = func, args, state

    def __call__(self, *args):
        raise AssertionError("never called while pickling")

    def __reduce__(self):
        return (self.func, self.args) if self.state is None else (self.func, self.args, self.state)


class HostilePickler(pickle._Pickler):
    """The pure-Python pickler, writing Global objects as GLOBAL opcodes."""
    def save(self, obj, save_persistent_id=True):
        if isinstance(obj, Global):
            self.write(pickle.GLOBAL + f"{obj.module}\n{obj.name}\n".encode())
            return
        super().save(obj, save_persistent_id)


HOSTILE = types.ModuleType("hostile_pickle")
HOSTILE.Pickler, HOSTILE.dump = HostilePickler, pickle.dump


def tensor_equal(t, ref):
    a = torch.from_numpy(t.float32())
    return (list(t.shape) == list(ref.shape) and t.dtype == str(ref.dtype).split(".")[1]
            and torch.equal(a, ref.float()))


class Reads(unittest.TestCase):
    """What torch.save writes reads back as torch.load reads it."""
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)

    def path(self, name):
        return os.path.join(self.tmp.name, name)

    def sample(self):
        g = torch.Generator().manual_seed(0)
        base = torch.randn(5, 7, generator=g)
        tensors = {f"t_{d}": (base * 50).to(d) for d in (
            torch.float32, torch.float64, torch.float16, torch.bfloat16, torch.int64, torch.int32,
            torch.int16, torch.int8, torch.uint8, torch.bool)}
        tensors.update(transposed=base.t(), sliced=base[1:4, 2:5], expanded=base[:1].expand(3, 7),
                       scalar=torch.tensor(2.5), empty=torch.zeros(0, 3), shared=base[2])
        obj = {"state_dict": collections.OrderedDict(tensors),
               "param": torch.nn.Parameter(base[0].clone()),
               "hyper_parameters": {"config": OmegaConf.create(
                   {"a": {"b": 3, "c": [1, 2.5, "${a.b}"], "d": None}, "e": float("inf")})},
               "plain": {"set": {1, 2}, "frozen": frozenset({3}), "bytes": b"\x00\xffab", "no bytes": b"",
                         "numpy": [np.float64(1.5), np.int64(-3), np.float32(0.25), np.bool_(True)],
                         "tuple": (1, "x", None, True), 7: [1.5, -2], "big": 2 ** 70}}
        return obj, tensors

    def check(self, path, obj, tensors):
        got, placeholders = S.load(path)
        self.assertEqual(placeholders, [])
        for k, ref in tensors.items():
            with self.subTest(tensor=k):
                self.assertIsInstance(got["state_dict"][k], S.Tensor)
                self.assertTrue(tensor_equal(got["state_dict"][k], ref))
        self.assertTrue(tensor_equal(got["param"], obj["param"].detach()))
        self.assertTrue(got["param"].requires_grad)
        self.assertEqual(got["plain"], obj["plain"])
        self.assertEqual(S.omegaconf_plain(got["hyper_parameters"]["config"]),
                         {"a": {"b": 3, "c": [1, 2.5, "${a.b}"], "d": None}, "e": float("inf")})
        # Views share their storage, as in the file.
        sd = got["state_dict"]
        self.assertIs(sd["shared"].storage, sd["transposed"].storage)
        self.assertEqual(sd["expanded"].stride, (0, 1))

    def test_zip_torch2_and_legacy(self):
        obj, tensors = self.sample()
        for name, save in (("zip", lambda p: torch.save(obj, p)),
                           ("torch2", lambda p: save_as_torch2(obj, p)),
                           ("legacy", lambda p: torch.save(obj, p, _use_new_zipfile_serialization=False))):
            with self.subTest(format=name):
                p = self.path(name + ".pt")
                save(p)
                self.check(p, obj, tensors)

    def test_damaged_files(self):
        obj, _ = self.sample()
        p = self.path("good.pt")
        torch.save(obj, p)
        with zipfile.ZipFile(p) as z:
            recs = {n: z.read(n) for n in z.namelist()}
        storage = next(n for n in recs if "/data/" in n)

        def rewrite(name, edit):
            q = self.path(name)
            with zipfile.ZipFile(q, "w") as z:
                for n, v in recs.items():
                    v = edit(n, v)
                    if v is not None:
                        z.writestr(n, v)
            return q
        for name, edit, phrase in (
                ("short.pt", lambda n, v: v[:-1] if n == storage else v, "bytes, its storage"),
                ("missing.pt", lambda n, v: None if n == storage else v, "is missing"),
                ("nopkl.pt", lambda n, v: None if n.endswith("data.pkl") else v, "without one data.pkl"),
                ("cut.pt", lambda n, v: v[:len(v) // 2] if n.endswith("data.pkl") else v, "not a valid pickle")):
            with self.subTest(name):
                with self.assertRaises(S.ReadError) as e:
                    S.load(rewrite(name, edit))
                self.assertIn(phrase, str(e.exception))
        legacy = self.path("legacy.pt")
        torch.save(obj, legacy, _use_new_zipfile_serialization=False)
        with open(legacy, "rb") as f:
            data = f.read()
        for cut in (10, len(data) // 2, len(data) - 3):
            with open(self.path("cut_legacy.pt"), "wb") as f:
                f.write(data[:cut])
            with self.subTest(cut=cut), self.assertRaises(S.ReadError):
                S.load(self.path("cut_legacy.pt"))


class Hostile(unittest.TestCase):
    """The malicious table: refused, nothing ran, no output."""
    @classmethod
    def setUpClass(cls):
        cls.model, _ = G.build(G.MODELS[MODEL])
        cls.arch = G.MODELS[MODEL]["arch"]

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)
        self.sentinel = os.path.join(self.tmp.name, "PWNED")

    def payloads(self):
        """(name, object that would create the sentinel if unpickled by pickle, global named)."""
        s = self.sentinel
        touch = f"touch {s}"
        code = f"open({s!r}, 'w').close()"
        return [
            ("os.system", Call(Global("os", "system"), touch), "os.system"),
            ("posix.system", Call(Global("posix", "system"), touch), "posix.system"),
            ("builtins.eval", Call(Global("builtins", "eval"), code), "builtins.eval"),
            ("__builtin__.exec", Call(Global("__builtin__", "exec"), code), "builtins.exec"),
            ("builtins.__import__", Call(Call(Global("builtins", "getattr"),
                                              Call(Global("builtins", "__import__"), "os"), "system"), touch),
             "builtins.getattr"),
            ("builtins.__import__ alone", Call(Global("builtins", "__import__"), "os"), "builtins.__import__"),
            ("importlib.import_module alone", Call(Global("importlib", "import_module"), "os"),
             "importlib.import_module"),
            ("subprocess.Popen", Call(Global("subprocess", "Popen"), ["touch", s]), "subprocess.Popen"),
            ("importlib.import_module", Call(Call(Global("builtins", "getattr"),
                                                  Call(Global("importlib", "import_module"), "os"), "system"),
                                             touch), "builtins.getattr"),
            ("functools.partial", Call(Call(Global("functools", "partial"), Global("os", "system"), touch)),
             "functools.partial"),
            ("operator.attrgetter", Call(Call(Call(Global("operator", "attrgetter"), "system"),
                                              Call(Global("importlib", "import_module"), "os")), touch),
             "operator.attrgetter"),
            ("BUILD on a placeholder", Call(Global("pytorch_lightning.utilities.parsing", "AttributeDict"),
                                            state={"x": Call(Global("os", "system"), touch)}), "os.system"),
        ]

    def convert(self, path):
        out = os.path.join(self.tmp.name, "out.safetensors")
        se = io.StringIO()
        with contextlib.redirect_stderr(se), contextlib.redirect_stdout(io.StringIO()):
            rc = C.main([path, out])
        return rc, se.getvalue(), out

    def expect_refused(self, path, *phrases):
        rc, se, out = self.convert(path)
        self.assertEqual(rc, 1, se)
        self.assertEqual(len(se.strip().splitlines()), 1, se)
        self.assertIn("refused, nothing converted", se)
        for p in phrases:
            self.assertIn(p, se)
        self.assertFalse(os.path.exists(out))
        self.assertFalse(os.path.exists(self.sentinel), "the payload ran")
        self.assertEqual(os.listdir(self.tmp.name), [os.path.basename(path)])

    def save(self, ckpt, fmt="zip"):
        p = os.path.join(self.tmp.name, "in.pth")
        if fmt == "torch2":
            save_as_torch2(ckpt, p, pickle_module=HOSTILE)
        else:
            torch.save(ckpt, p, pickle_module=HOSTILE, _use_new_zipfile_serialization=fmt == "zip")
        return p

    def test_payloads_in_hyper_parameters(self):
        for name, payload, named in self.payloads():
            with self.subTest(name):
                ckpt = published_checkpoint(self.model, self.arch)
                ckpt["hyper_parameters"]["evil"] = payload
                self.expect_refused(self.save(ckpt), f"names {named} at hyper_parameters.evil")
                os.unlink(os.path.join(self.tmp.name, "in.pth"))
        # The same objects through the real pickler would run: the table is live.
        pickle.loads(pickle.dumps(Call(os.system, f"touch {self.sentinel}")))
        self.assertTrue(os.path.exists(self.sentinel))

    def test_payload_places_and_formats(self):
        touch = Call(Global("os", "system"), f"touch {self.sentinel}")
        for fmt, where, edit in (
                ("zip", "state_dict['model.evil']", lambda c: c["state_dict"].__setitem__("model.evil", touch)),
                ("zip", "optimizer_states[0].state[0].exp_avg",
                 lambda c: c["optimizer_states"].append({"state": {0: {"exp_avg": touch}}})),
                ("zip", "callbacks", lambda c: c.__setitem__("callbacks", {"ModelCheckpoint": [1, touch]})),
                ("legacy", "hyper_parameters.config", lambda c: c["hyper_parameters"].__setitem__("config", touch)),
                ("torch2", "loops.fit_loop", lambda c: c.__setitem__("loops", {"fit_loop": touch}))):
            with self.subTest(fmt=fmt, where=where):
                ckpt = published_checkpoint(self.model, self.arch)
                edit(ckpt)
                self.expect_refused(self.save(ckpt, fmt), f"names os.system at {where}")
                os.unlink(os.path.join(self.tmp.name, "in.pth"))

    def test_protocol_4_and_persistent_ids(self):
        # What pickling os.system really writes (STACK_GLOBAL posix system), in a zip.
        p = os.path.join(self.tmp.name, "in.pth")

        class Evil:
            def __reduce__(s):
                return os.system, (f"touch {self.sentinel}",)
        for data, phrase in ((pickle.dumps({"state_dict": {"x": Evil()}}, protocol=4),
                              "names posix.system at state_dict.x"),
                             (b"\x80\x02\x82\x01.", "extension registry"),
                             # a persistent id that is not a storage (a pickled module in old files)
                             (b"\x80\x02(X\x06\x00\x00\x00moduleq\x00tQ.", "not a storage")):
            with self.subTest(phrase):
                with zipfile.ZipFile(p, "w") as z:
                    z.writestr("archive/data.pkl", data)
                self.expect_refused(p, phrase)

    def test_allowed_function_with_hostile_arguments(self):
        rebuild = Global("torch._utils", "_rebuild_tensor_v2")
        storage = Global("torch", "FloatStorage")
        for name, payload, phrase in (
                ("a string for the storage", Call(rebuild, f"touch {self.sentinel}", 0, (2,), (1,), False,
                                                  collections.OrderedDict()), "is not a storage"),
                ("a hook", Call(rebuild, torch.ones(2).storage(), 0, (2,), (1,), False,
                                collections.OrderedDict(h=Global("os", "system"))), "names os.system"),
                ("past the storage", Call(rebuild, torch.ones(2).storage(), 0, (3,), (1,), False,
                                          collections.OrderedDict()), "reach past the storage"),
                ("copyreg._reconstructor", Call(Global("copyreg", "_reconstructor"), rebuild, rebuild, None),
                 "names copyreg._reconstructor"),
                ("allowed globals, used plainly", [Call(Global("collections", "OrderedDict")), storage], None)):
            with self.subTest(name):
                ckpt = published_checkpoint(self.model, self.arch)
                ckpt["hyper_parameters"]["evil"] = payload
                if phrase is None:  # plain use of allowed globals converts
                    rc, se, out = self.convert(self.save(ckpt))
                    self.assertEqual(rc, 0, se)
                    os.unlink(out)
                else:
                    self.expect_refused(self.save(ckpt), phrase, "hyper_parameters.evil")
                os.unlink(os.path.join(self.tmp.name, "in.pth"))

    def test_state_set_on_reader_objects_is_refused(self):
        # BUILD (setattr / __setstate__) on an allowed function or a storage type.
        for target in (Global("torch._utils", "_rebuild_tensor_v2"), Global("torch", "FloatStorage")):
            with self.subTest(target.name):
                ckpt = published_checkpoint(self.model, self.arch)
                ckpt["hyper_parameters"]["evil"] = BuildOn(target, {"__defaults__": (1,)})
                self.expect_refused(self.save(ckpt), "sets the state of")
                os.unlink(os.path.join(self.tmp.name, "in.pth"))

    def test_placeholders_only_store_data(self):
        # Lightning's classes in parts the model does not use: inert, converted, and said so.
        ckpt = published_checkpoint(self.model, self.arch)
        ad = Global("pytorch_lightning.utilities.parsing", "AttributeDict")
        ckpt["loops"] = {"fit_loop": Call(ad, {"a": 1}, state={"b": [2]}),
                         "x": Call(Global("lightning.fabric", "anything_at_all"), "touch", "x")}
        rc, se, out = self.convert(self.save(ckpt))
        self.assertEqual(rc, 0, se)
        self.assertTrue(os.path.exists(out))
        obj, placeholders = S.load(os.path.join(self.tmp.name, "in.pth"))
        self.assertEqual(placeholders, ["lightning.fabric.anything_at_all", "pytorch_lightning.utilities.parsing.AttributeDict"])
        fit = obj["loops"]["fit_loop"]
        self.assertEqual((fit.args, fit.state), (({"a": 1},), {"b": [2]}))
        self.assertEqual(obj["loops"]["x"].args, ("touch", "x"))


class BuildOn:
    """Pickled as `target` followed by BUILD with `state` (setting attributes on it)."""
    def __init__(self, target, state):
        self.target, self.state = target, state


def _save_build_on(self, obj, save_persistent_id=True):
    if isinstance(obj, BuildOn):
        self.save(obj.target)
        self.save(obj.state)
        self.write(pickle.BUILD)
        return
    HostilePickler.save(self, obj, save_persistent_id)


HOSTILE.Pickler = type("HostilePicklerWithBuild", (HostilePickler,), {"save": _save_build_on})


if __name__ == "__main__":
    unittest.main()
