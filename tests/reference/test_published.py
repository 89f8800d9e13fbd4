#!/usr/bin/python3
"""The published checkpoint as it really is, not only our reading of it: saved by PyTorch
2.x (its zip records, read here by Debian's 1.13), with tensors the released model does
not use (skipped, as the official loader's strict=False does), a config pickled as an
OmegaConf DictConfig or a plain dict, classes this Python lacks in parts the model does
not use; and weights/join_shards.py on the shards the official repository ships.

What torch 2.x changed in the file (torch/serialization.py `_save` and the C++
PyTorchStreamWriter) and what 1.13 makes of it:
- zip records added next to data.pkl, data/N and version: `byteorder` (2.1),
  `.data/serialization_id`, `.format_version`, `.storage_alignment` (later 2.x). 1.13's
  `_load` reads only data.pkl and data/N by name and ignores the others; `version` stays 3,
  which 1.13 supports.
- data.pkl still names storages by their legacy typed class (`torch.FloatStorage`, via
  `_pickle_storage_type()`) and tensors by `torch._utils._rebuild_tensor_v2`; the converter's
  reader (weights/safe_pickle.py, not torch.load) rebuilds those. Only the new unsigned
  dtypes (uint16/32/64, not in a float checkpoint) use `_rebuild_tensor_v3`, which it
  refuses, naming it.
- `weights_only=True` became torch.load's default in 2.6; it concerns loading, not the
  file. The converter never uses torch.load: its reader allows only the globals tensors,
  plain data and OmegaConf's containers need (test_safe_pickle.py).
"""
import contextlib
import io
import os
import pickle
import sys
import tempfile
import types
import unittest
import zipfile

import torch
from omegaconf import OmegaConf

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "..", "weights"))
import convert_checkpoint as C  # noqa: E402
import join_shards as J  # noqa: E402
import make_golden as G  # noqa: E402
import safetensors_io as st  # noqa: E402
from test_convert import lightning_checkpoint  # noqa: E402

MODEL = "postnorm_posenc"
# Entries a training checkpoint may carry that the released model does not use.
UNUSED = {"model.loss_fn.pos_weight": torch.ones(3), "model.backbone_ema.cls_token": torch.zeros(1, 4),
          "teacher.backbone.cls_token": torch.zeros(1, 4), "model.step_count": 7}


class _Unwritable(io.RawIOBase):
    """A stream without seek, so that zipfile writes data descriptors as PyTorch's writer does."""
    def __init__(self, f):
        self.f = f

    def writable(self):
        return True

    def write(self, b):
        return self.f.write(b)


def save_as_torch2(obj, path, **save_args):
    """torch.save, then the archive rewritten with the records and layout torch 2.x writes:
    root folder `archive`, data.pkl, byteorder, data/N, version, and the later metadata."""
    buf = io.BytesIO()
    torch.save(obj, buf, **save_args)
    with zipfile.ZipFile(io.BytesIO(buf.getvalue())) as z:
        records = {n.split("/", 1)[1]: z.read(n) for n in z.namelist()}
    order = ["data.pkl", "byteorder"] + sorted((n for n in records if n.startswith("data/")),
                                               key=lambda n: int(n[5:])) + ["version"]
    records["byteorder"] = sys.byteorder.encode()
    extra = {".data/serialization_id": b"1234567890123456789012345678901234567890",
             ".format_version": b"1", ".storage_alignment": b"64"}
    with open(path, "wb") as f, zipfile.ZipFile(_Unwritable(f), "w", zipfile.ZIP_STORED) as z:
        for n in order:
            z.writestr("archive/" + n, records[n])
        for n, v in extra.items():
            z.writestr("archive/" + n, v)


def published_checkpoint(model, arch, config_as="DictConfig"):
    """The released checkpoint as we expect it: Lightning layout plus unused entries."""
    ckpt = lightning_checkpoint(model, arch)
    ckpt["state_dict"].update(UNUSED)
    if config_as == "dict":
        ckpt["hyper_parameters"]["config"] = arch.config()
    return ckpt


def write_published_checkpoint(path):
    """For tests/cli/test_published_model.sh: a published-style checkpoint of a golden model."""
    model, _ = G.build(G.MODELS[MODEL])
    save_as_torch2(published_checkpoint(model, G.MODELS[MODEL]["arch"]), path)


class Published(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.model, _ = G.build(G.MODELS[MODEL])
        cls.arch = G.MODELS[MODEL]["arch"]

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def path(self, name):
        return os.path.join(self.tmp.name, name)

    def convert(self, src, name="out.safetensors"):
        out = self.path(name)
        if os.path.exists(out):
            os.unlink(out)
        so, se = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
            rc = C.main([src, out, "--dtype", "f32"])
        return rc, so.getvalue(), se.getvalue(), out

    def assert_model_file(self, out):
        tensors, meta, _ = st.load(out)
        sd = self.model.state_dict()
        self.assertEqual(list(tensors), list(sd))
        for k, v in sd.items():
            self.assertTrue(torch.equal(tensors[k], v.float()), k)
        return meta

    def test_torch2_archive_loads_in_1_13(self):
        ckpt = published_checkpoint(self.model, self.arch)
        p = self.path("torch2.pth")
        save_as_torch2(ckpt, p)
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
            self.assertTrue(all(i.flag_bits & 0x08 for i in z.infolist()))  # data descriptors
        self.assertIn("archive/byteorder", names)
        self.assertIn("archive/.data/serialization_id", names)
        back = torch.load(p, map_location="cpu")
        for k, v in ckpt["state_dict"].items():
            self.assertTrue(torch.equal(back["state_dict"][k], v) if torch.is_tensor(v) else back["state_dict"][k] == v, k)
        rc, so, se, out = self.convert(p)
        self.assertEqual(rc, 0, se)
        self.assert_model_file(out)
        # The same bytes as converting the file 1.13 itself writes.
        p13 = self.path("torch113.pth")
        torch.save(ckpt, p13)
        rc, _, se, out13 = self.convert(p13, "out13.safetensors")
        self.assertEqual(rc, 0, se)
        with open(out, "rb") as a, open(out13, "rb") as b:
            self.assertEqual(a.read(), b.read())

    def test_legacy_format_loads(self):
        p = self.path("legacy.pth")
        torch.save(published_checkpoint(self.model, self.arch), p, _use_new_zipfile_serialization=False)
        rc, _, se, out = self.convert(p)
        self.assertEqual(rc, 0, se)
        self.assert_model_file(out)

    def test_unused_tensors_are_reported_and_skipped(self):
        p = self.path("unused.pth")
        torch.save(published_checkpoint(self.model, self.arch), p)
        rc, so, se, out = self.convert(p)
        self.assertEqual(rc, 0, se)
        self.assertIn(f"skipped {len(UNUSED)} state_dict entries the model does not use", so)
        for k in UNUSED:
            self.assertIn(k, so)
        self.assert_model_file(out)

    def test_config_as_dict_or_dictconfig(self):
        outs = []
        for config_as in ("DictConfig", "dict"):
            ckpt = published_checkpoint(self.model, self.arch, config_as)
            self.assertEqual(OmegaConf.is_config(ckpt["hyper_parameters"]["config"]), config_as == "DictConfig")
            p = self.path(f"cfg_{config_as}.pth")
            torch.save(ckpt, p)
            rc, _, se, out = self.convert(p, f"cfg_{config_as}.safetensors")
            self.assertEqual(rc, 0, se)
            outs.append(self.assert_model_file(out))
        self.assertEqual(outs[0], outs[1])
        # hyper_parameters itself a DictConfig (Lightning keeps an OmegaConf container as it is)
        ckpt = published_checkpoint(self.model, self.arch, "dict")
        ckpt["hyper_parameters"] = OmegaConf.create({"config": self.arch.config()})
        p = self.path("hp_dictconfig.pth")
        torch.save(ckpt, p)
        rc, _, se, out = self.convert(p)
        self.assertEqual(rc, 0, se)
        self.assertEqual(self.assert_model_file(out), outs[0])

    def save_with_lightning_class(self, ckpt, where, p):
        """Pickles `ckpt` with `where(ckpt, cls)` placing instances of Lightning's AttributeDict
        (a class defined here under Lightning's module name, as Lightning is not installed)."""
        names = ("pytorch_lightning", "pytorch_lightning.utilities", "pytorch_lightning.utilities.parsing")
        mods = {n: types.ModuleType(n) for n in names}

        class AttributeDict(dict):
            pass
        AttributeDict.__module__, AttributeDict.__qualname__ = names[-1], "AttributeDict"
        mods[names[-1]].AttributeDict = AttributeDict
        sys.modules.update(mods)
        try:
            where(ckpt, AttributeDict)
            torch.save(ckpt, p)
        finally:
            for n in names:
                del sys.modules[n]

    def test_lightning_classes(self):
        # In a part the model does not use: read as inert data, converted, and said so.
        ckpt = published_checkpoint(self.model, self.arch)
        p = self.path("lightning.pth")

        def in_hparams(c, cls):
            c["hyper_parameters"] = cls(c["hyper_parameters"])
            c["loops"] = {"fit_loop": cls(state="x")}
        self.save_with_lightning_class(ckpt, in_hparams, p)
        rc, so, se, out = self.convert(p)
        self.assertEqual(rc, 0, se)
        self.assertIn("read as inert data: pytorch_lightning.utilities.parsing.AttributeDict", so)
        self.assert_model_file(out)
        # Where the model needs it: one line naming the class.
        ckpt = published_checkpoint(self.model, self.arch, "dict")

        def in_config(c, cls):
            c["hyper_parameters"]["config"] = cls(c["hyper_parameters"]["config"])
        self.save_with_lightning_class(ckpt, in_config, p)
        rc, so, se, out = self.convert(p)
        self.assertEqual(rc, 1)
        self.assertEqual(len(se.strip().splitlines()), 1, se)
        self.assertIn("hyper_parameters.config is a pytorch_lightning.utilities.parsing.AttributeDict, "
                      "which the converter reads only as inert data", se)
        self.assertFalse(os.path.exists(out))

    def test_missing_needed_tensor_is_named(self):
        ckpt = published_checkpoint(self.model, self.arch)
        name = "model.dense_xyz_mapping.decoder.1.linear2.weight"
        del ckpt["state_dict"][name]
        p = self.path("missing.pth")
        torch.save(ckpt, p)
        rc, _, se, out = self.convert(p)
        self.assertEqual(rc, 1)
        self.assertEqual(len(se.strip().splitlines()), 1, se)
        self.assertIn(f"lacks tensor {name[len('model.'):]}", se)
        self.assertFalse(os.path.exists(out))

    def test_tensor_rebuilt_by_a_newer_torch_is_named(self):
        # A file whose tensor needs a rebuild function the reader lacks (torch >= 2.3 writes
        # _rebuild_tensor_v3 for uint16/32/64): refused, naming it and where, in one line.
        ckpt = published_checkpoint(self.model, self.arch)
        data = pickle.dumps(ckpt["state_dict"]["model.backbone.cls_token"])
        self.assertIn(b"_rebuild_tensor_v2", data)
        buf = io.BytesIO()
        torch.save(ckpt, buf)
        with zipfile.ZipFile(io.BytesIO(buf.getvalue())) as z:
            recs = {n: z.read(n) for n in z.namelist()}
        pkl = [n for n in recs if n.endswith("/data.pkl")][0]
        # same length, so the pickle's framing stays valid
        recs[pkl] = recs[pkl].replace(b"_rebuild_tensor_v2", b"_rebuild_tensor_v9", 1)
        p = self.path("newer.pth")
        with zipfile.ZipFile(p, "w", zipfile.ZIP_STORED) as z:
            for n, v in recs.items():
                z.writestr(n, v)
        rc, _, se, out = self.convert(p)
        self.assertEqual(rc, 1)
        self.assertEqual(len(se.strip().splitlines()), 1, se)
        self.assertIn("names torch._utils._rebuild_tensor_v9 at state_dict['model.backbone.cls_token']", se)
        self.assertFalse(os.path.exists(out))


class JoinShards(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)
        self.src = os.path.join(self.tmp.name, "ckpt.pth")
        torch.save({"state_dict": {"model.x": torch.arange(5000.0)}}, self.src)
        with open(self.src, "rb") as f:
            self.data = f.read()

    def shards(self, names_sizes=None, step=4096):
        d = os.path.join(self.tmp.name, "checkpoints")
        os.makedirs(d, exist_ok=True)
        pieces = [self.data[i:i + step] for i in range(0, len(self.data), step)]
        names = [f"part_a{chr(ord('a') + i)}" for i in range(len(pieces))]
        for n, piece in zip(names, pieces):
            with open(os.path.join(d, n), "wb") as f:
                f.write(piece)
        return d, names

    def join(self, d):
        out = os.path.join(self.tmp.name, "joined.pth")
        se = io.StringIO()
        with contextlib.redirect_stderr(se), contextlib.redirect_stdout(io.StringIO()):
            rc = J.main([d, out])
        return rc, se.getvalue(), out

    def expect_failure(self, d, phrase):
        rc, se, out = self.join(d)
        self.assertEqual(rc, 1)
        self.assertEqual(len(se.strip().splitlines()), 1, se)
        self.assertIn(phrase, se)
        self.assertFalse(os.path.exists(out))
        self.assertEqual([n for n in os.listdir(self.tmp.name) if ".tmp" in n], [])

    def test_join(self):
        d, names = self.shards()
        self.assertGreater(len(names), 2)
        rc, se, out = self.join(d)
        self.assertEqual(rc, 0, se)
        with open(out, "rb") as f:
            self.assertEqual(f.read(), self.data)
        self.assertTrue(torch.equal(torch.load(out)["state_dict"]["model.x"], torch.arange(5000.0)))

    def test_numeric_suffixes(self):
        d = os.path.join(self.tmp.name, "numeric")
        os.makedirs(d)
        for i in range(0, len(self.data), 8000):
            with open(os.path.join(d, f"part_{i // 8000:02d}"), "wb") as f:
                f.write(self.data[i:i + 8000])
        rc, se, _ = self.join(d)
        self.assertEqual(rc, 0, se)

    def test_missing_shard(self):
        d, names = self.shards()
        os.unlink(os.path.join(d, names[1]))
        self.expect_failure(d, f"a shard is missing in {d}: {names[2]} comes after {names[0]}")
        d, names = self.shards()
        os.unlink(os.path.join(d, names[0]))
        self.expect_failure(d, f"{names[1]} comes first")

    def test_truncated_shard(self):
        d, names = self.shards()
        with open(os.path.join(d, names[1]), "r+b") as f:
            f.truncate(100)
        self.expect_failure(d, f"shard {os.path.join(d, names[1])} is truncated: 100 bytes")

    def test_truncated_last_shard(self):
        d, names = self.shards()
        last = os.path.join(d, names[-1])
        with open(last, "r+b") as f:
            f.truncate(os.path.getsize(last) - 10)
        self.expect_failure(d, f"is the last shard {last} truncated?")

    def test_corrupt_shard(self):
        d, names = self.shards()
        with open(os.path.join(d, names[1]), "r+b") as f:
            f.seek(100)
            f.write(b"\xff" * 8)
        self.expect_failure(d, "fails its CRC check")

    def test_no_shards(self):
        d = os.path.join(self.tmp.name, "empty")
        os.makedirs(d)
        self.expect_failure(d, "holds no shards part_*")
        self.expect_failure(os.path.join(self.tmp.name, "nowhere"), "cannot list")


if __name__ == "__main__":
    unittest.main()
