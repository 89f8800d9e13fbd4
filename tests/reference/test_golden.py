#!/usr/bin/python3
"""The reference against independent computations, and the golden files' reproducibility:
- the UDF gradient (autograd through UDF, lifting incl. self-attention among points, point
  encoder incl. posenc) equals central finite differences of sum(distances) in float64;
- the antialiased bicubic resize equals PIL's (float images, per channel);
- the DINOv2 position table resize equals the formula of reference-model.md section 3;
- make_golden.py --check reproduces the committed files within its stated bounds, and fails
  when a committed tensor is off by more."""
import contextlib
import io
import math
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

import numpy as np
import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "..", "weights"))
import make_golden as G  # noqa: E402
import nemo_ref as R  # noqa: E402
import safetensors_io as st  # noqa: E402


class UdfGradient(unittest.TestCase):
    def test_finite_differences(self):
        for name in G.MODELS:
            with self.subTest(model=name):
                model = G.model_from_file(os.path.join(G.GOLDEN, name, "model.safetensors"))
                inp, _, _ = st.load(os.path.join(G.GOLDEN, name, "inputs.safetensors"))
                golden, _, _ = st.load(os.path.join(G.GOLDEN, name, "encoder.safetensors"))
                model = model.double()
                mem = golden["cross_view.output"].double()
                q0 = inp["sample_points"].double()

                def total(q):
                    with torch.no_grad():
                        return model.udf(q, mem)[0].sum().item()

                q = q0.clone().requires_grad_(True)
                dist, _ = model.udf(q, mem)
                (g64,) = torch.autograd.grad(dist.sum(), q, retain_graph=True)
                h = 1e-5
                for i in (0, 7, len(q0) - 1):
                    for c in range(3):
                        qp, qm = q0.clone(), q0.clone()
                        qp[i, c] += h
                        qm[i, c] -= h
                        fd = (total(qp) - total(qm)) / (2 * h)
                        self.assertAlmostEqual(fd, g64[i, c].item(), delta=1e-6 * (1 + abs(fd)),
                                               msg=f"point {i} coord {c}")
                # The float32 golden gradient is that gradient to float32 accuracy: measured
                # max error 1.3e-6 and 3.8e-6 of the largest entry (the two models), 26x margin.
                torch.testing.assert_close(golden["gradients_raw"].double(), g64, rtol=0, atol=1e-4 * g64.abs().max().item())
                # Points are coupled (self-attention / lifting): d dist_j / d q_i != 0 for j != i.
                (gj,) = torch.autograd.grad(dist[1, 0], q)
                self.assertGreater(gj[0].abs().max().item(), 0.0)


class Preprocess(unittest.TestCase):
    def test_resize_matches_pil(self):
        from PIL import Image
        g = torch.Generator().manual_seed(5)
        for (h, w), S in (((70, 81), 32), ((30, 23), 32), ((100, 130), 28), ((57, 200), 40)):
            img = torch.rand(h, w, 3, generator=g)
            nh, nw = (S, int(S * w / h)) if h <= w else (int(S * h / w), S)
            ours = F.interpolate(img.permute(2, 0, 1)[None], size=(nh, nw), mode="bicubic",
                                 align_corners=False, antialias=True)[0]
            for c in range(3):
                pil = Image.fromarray(img[:, :, c].numpy().astype(np.float32), mode="F")
                ref = torch.from_numpy(np.array(pil.resize((nw, nh), Image.BICUBIC), dtype=np.float32))
                torch.testing.assert_close(ours[c], ref, rtol=0, atol=2e-5, msg=f"{h}x{w} -> {nh}x{nw}")

    def test_crop_offsets_round_half_even(self):
        x = torch.rand(1, 37, 70, 3)
        pre = R.preprocess(x, 32)  # 37x70 -> 32x60: crop offsets round(0) = 0, round(14) = 14
        img = torch.rand(1, 32, 37, 3)  # no resize (short side == S); left offset round(2.5) = 2
        got = R.preprocess(img, 32)
        mean = torch.tensor(R.IMAGENET_MEAN)
        std = torch.tensor(R.IMAGENET_STD)
        torch.testing.assert_close(got[0].permute(1, 2, 0), (img[0, :, 2:34] - mean) / std)
        self.assertEqual(tuple(pre.shape), (1, 3, 32, 32))


def cubic(x, A=-0.75):
    x = abs(x)
    if x <= 1:
        return ((A + 2) * x - (A + 3)) * x * x + 1
    if x < 2:
        return ((A * x - 5 * A) * x + 8 * A) * x - 4 * A
    return 0.0


class PosEmbed(unittest.TestCase):
    def test_resize_formula(self):
        for M, g in ((5, 4), (3, 4), (37, 16)):
            a = R.Arch(img_size=14 * g, vit_dim=64, vit_depth=1, pos_grid=M, d=64)
            vit = R.DinoViT(a)
            with torch.no_grad():
                vit.pos_embed.copy_(torch.randn(vit.pos_embed.shape, generator=torch.Generator().manual_seed(M)))
                got = vit.resized_pos_embed(g)[0].double()
            table = vit.pos_embed[0, 1:].detach().double().reshape(M, M, -1)
            s = M / (g + 0.1)
            W = torch.zeros(g, M, dtype=torch.float64)
            for o in range(g):
                src = (o + 0.5) * s - 0.5
                f = math.floor(src)
                for k in range(-1, 3):
                    W[o, min(max(f + k, 0), M - 1)] += cubic(src - (f + k))
            want = torch.einsum("ai,bj,ijc->abc", W, W, table).reshape(g * g, -1)
            torch.testing.assert_close(got[1:], want, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(got[0], vit.pos_embed[0, 0].detach().double())


class Reproducible(unittest.TestCase):
    def test_check_mode(self):
        r = subprocess.run([sys.executable, os.path.join(HERE, "make_golden.py"), "--check"],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)

    def test_check_detects_changes(self):
        """A committed tensor off by 3x the bound, or a weight off by one bf16 step outside the
        calibrated tensors, fails the check (so the bounds are not vacuous)."""
        golden = G.GOLDEN
        with tempfile.TemporaryDirectory() as tmp:
            try:
                G.GOLDEN = tmp
                for name in G.MODELS:
                    shutil.copytree(os.path.join(golden, name), os.path.join(tmp, name))
                with contextlib.redirect_stdout(io.StringIO()):
                    self.assertEqual(G.check(), 0)
                for file, key, change in (
                        ("decoder", "pts3d", lambda t: t + 3 * G.CHECK_BOUND * t.abs().max()),
                        ("model", "backbone.norm.weight", lambda t: (t.view(torch.int32) + 0x10000).view(torch.float32))):
                    path = os.path.join(tmp, "prenorm_bnout", f"{file}.safetensors")
                    shutil.copy(os.path.join(golden, "prenorm_bnout", f"{file}.safetensors"), path)
                    tensors, meta, dts = st.load(path)
                    tensors[key] = change(tensors[key])
                    st.save(path, list(tensors.items()), metadata=meta, dtypes=dts)
                    err = io.StringIO()
                    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                        self.assertEqual(G.check(), 1)
                    self.assertIn(key, err.getvalue())
                    shutil.copy(os.path.join(golden, "prenorm_bnout", f"{file}.safetensors"), path)
            finally:
                G.GOLDEN = golden


if __name__ == "__main__":
    unittest.main()
