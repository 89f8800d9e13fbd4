#!/usr/bin/python3
"""safetensors_io: round trips, exact BF16/F16 rounding, header layout, and rejection of bad files."""
import json
import os
import struct
import sys
import tempfile
import unittest

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "weights"))
import safetensors_io as st  # noqa: E402


class SafetensorsIO(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()
        self.path = os.path.join(self.dir.name, "t.safetensors")

    def tearDown(self):
        self.dir.cleanup()

    def test_round_trip_all_dtypes(self):
        g = torch.Generator().manual_seed(0)
        ts = [("a", torch.randn(3, 5, generator=g)), ("b.c", torch.randn(7, generator=g)),
              ("scalar", torch.tensor(3.0)), ("empty", torch.zeros(0, 4)), ("h", torch.randn(2, 3, 4, generator=g))]
        dts = {"a": "F32", "b.c": "BF16", "scalar": "F32", "empty": "F16", "h": "F16"}
        st.save(self.path, ts, metadata={"format": "x", "config": '{"k":1}'}, dtypes=dts)
        out, meta, got = st.load(self.path)
        self.assertEqual(list(out), [n for n, _ in ts])
        self.assertEqual(meta, {"format": "x", "config": '{"k":1}'})
        self.assertEqual(got, dts)
        for n, t in ts:
            ref = {"F32": t, "F16": t.half().float(), "BF16": t.bfloat16().float()}[dts[n]]
            self.assertEqual(tuple(out[n].shape), tuple(t.shape), n)
            self.assertTrue(torch.equal(out[n], ref), n)

    def test_bf16_rounds_to_nearest_even(self):
        # 1 + 2^-8 is halfway between bf16 neighbours 1 and 1 + 2^-7: ties go to the even one (1).
        vals = torch.tensor([1 + 2 ** -8, 1 + 3 * 2 ** -8, -2.5, 65504.0, 1e-40])
        st.save(self.path, [("v", vals)], dtypes="BF16")
        with open(self.path, "rb") as f:
            (n,) = struct.unpack("<Q", f.read(8))
            f.seek(8 + n)
            raw = struct.unpack("<5H", f.read(10))
        self.assertEqual(raw[0], 0x3F80)
        self.assertEqual(raw[1], 0x3F82)
        self.assertEqual(raw[2], 0xC020)
        out, _, _ = st.load(self.path)
        self.assertEqual(out["v"][0].item(), 1.0)

    def test_header_layout(self):
        st.save(self.path, [("x", torch.ones(3)), ("y", torch.ones(2, 2))], dtypes={"x": "F16"})
        with open(self.path, "rb") as f:
            (n,) = struct.unpack("<Q", f.read(8))
            header = json.loads(f.read(n))
            data = f.read()
        self.assertEqual((8 + n) % 8, 0)
        self.assertEqual(header["x"], {"dtype": "F16", "shape": [3], "data_offsets": [0, 6]})
        self.assertEqual(header["y"], {"dtype": "F32", "shape": [2, 2], "data_offsets": [6, 22]})
        self.assertEqual(len(data), 22)
        self.assertNotIn("__metadata__", header)

    def test_deterministic_bytes(self):
        t = [("z", torch.arange(10.0)), ("a", torch.ones(1))]
        st.save(self.path, t, metadata={"b": "1", "a": "2"})
        b1 = open(self.path, "rb").read()
        st.save(self.path, t, metadata={"b": "1", "a": "2"})
        self.assertEqual(b1, open(self.path, "rb").read())
        self.assertEqual([f for f in os.listdir(self.dir.name) if f.startswith(".tmp")], [])

    def test_rejects_bad_files(self):
        st.save(self.path, [("x", torch.ones(4))])
        good = open(self.path, "rb").read()
        with open(self.path, "wb") as f:
            f.write(good[:-1])  # data area shorter than the header claims
        with self.assertRaises(ValueError):
            st.load(self.path)
        with open(self.path, "wb") as f:
            f.write(struct.pack("<Q", 10 ** 6) + b"{}")
        with self.assertRaises(ValueError):
            st.load(self.path)
        with self.assertRaises(ValueError):
            st.save(self.path, [("x", torch.ones(1)), ("x", torch.ones(1))])
        with self.assertRaises(ValueError):
            st.save(self.path, [("x", torch.ones(1))], dtypes="I8")


if __name__ == "__main__":
    unittest.main()
