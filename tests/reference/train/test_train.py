#!/usr/bin/python3
"""Tests of the training pipeline: renderer geometry, data determinism and splits, the
initial NeMO frame, the losses against direct formulas, the training encoder/decoder
against the reference's inference path, the pose alignment on a known correction, and
(issue 21) the --device/--amp options on the CPU, the batched encoder, and exact resume
from checkpoints with and without data workers; (issue 33) the photograph textures and their
split, rendering to a deadline, the time schedule and the reference-side PnP.

  /usr/bin/python3 tests/reference/train/test_train.py
"""
import glob
import hashlib
import math
import os
import subprocess
import sys
import tempfile
import time
import unittest

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import dataset as ds  # noqa: E402
import evaluate as ev  # noqa: E402
import pretrain_backbone as pb  # noqa: E402
import render as rd  # noqa: E402
import runtime as rt  # noqa: E402
import train as tr  # noqa: E402

R_ = tr.R


class RenderTest(unittest.TestCase):
    def test_box_depth_and_pointmap(self):
        """A box of half extents (0.3, 0.2, 0.1) at distance 5 seen frontally: the centre ray
        hits z = 4.9; every target pixel's object point reprojects to that pixel."""
        box = rd.box_mesh(np.array([0.3, 0.2, 0.1]), rd.make_texture("checker", np.random.default_rng(0)))
        K = np.array([[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]])
        t = np.array([0.0, 0.0, 5.0])
        rgb, modal, amodal, pts = rd.render(K, 64, 64, np.zeros((64, 64, 3)), [(box, np.eye(3), t)], np.array([0, 0, 1.0]))
        self.assertTrue(modal[32, 32])
        self.assertAlmostEqual(pts[32, 32, 2], -0.1, places=9)
        # silhouette: |x| <= 80 * 0.3 / 4.9 = 4.9 px around the centre
        ys, xs = np.nonzero(modal)
        self.assertEqual((xs.min(), xs.max()), (28, 36))
        self.assertEqual((ys.min(), ys.max()), (29, 35))
        self._reprojects(K, np.eye(3), t, modal, pts)

    def _reprojects(self, K, R, t, mask, pts):
        ys, xs = np.nonzero(mask)
        c = pts[ys, xs] @ R.T + t
        uv = c @ K.T
        np.testing.assert_allclose(uv[:, :2] / uv[:, 2:], np.c_[xs, ys], atol=1e-6)

    def test_random_views(self):
        rng = np.random.default_rng(3)
        obj = rd.random_object(rng, rd.TRAIN_TEXTURES)
        for _ in range(3):
            v = ds.view(rng, obj, 48)
            self.assertFalse((v["modal"] & ~v["amodal"]).any(), "modal must lie inside amodal")
            self._reprojects(v["K"], v["R"], v["t"], v["amodal"], v["pointmap"])
            self.assertTrue(np.all(v["rgb"] >= 0) and np.all(v["rgb"] <= 1))

    def test_surface_samples_on_mesh(self):
        cyl = rd.cylinder_mesh(0.5, 0.8, rd.make_texture("dots", np.random.default_rng(1)), segments=64)
        p = cyl.sample_surface(500, np.random.default_rng(2))
        on_cap = np.isclose(np.abs(p[:, 2]), 0.4)
        r = np.linalg.norm(p[:, :2], axis=1)
        on_side = (r > 0.5 * math.cos(math.pi / 64) - 1e-9) & (r < 0.5 + 1e-9)
        self.assertTrue(np.all(on_cap | on_side))

    def test_splits_deterministic_and_disjoint(self):
        a = ds.make_split("train", 1, 2, 1, 32, seed=4)
        b = ds.make_split("train", 1, 2, 1, 32, seed=4)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
        h = ds.make_split("heldout", 1, 2, 0, 32, seed=4)
        self.assertFalse(np.array_equal(a["surface"], h["surface"]))
        self.assertFalse(set(rd.TRAIN_TEXTURES) & set(rd.HELDOUT_TEXTURES))

    def test_scenes_hold_the_held_out_object(self):
        split = ds.make_split("heldout", 2, 1, 0, 32, seed=4)
        sc = ds.make_scenes(2, 2, 96, seed=4)
        self.assertEqual(sc["scene_rgb"].shape, (2, 2, 96, 96, 3))
        for o in range(2):
            obj = rd.random_object(np.random.default_rng(np.random.SeedSequence([4, 1]).spawn(2)[o]),
                                   rd.HELDOUT_TEXTURES)
            self.assertEqual(obj.kind, split["kind"][o])  # the same object as the split's
            for k in range(2):
                x0, y0, x1, y1 = sc["scene_box"][o, k]
                self.assertTrue(0 < x0 < x1 < 96 and 0 < y0 < y1 < 96, sc["scene_box"][o, k])
                # the box is the target's projection: its centre is the projected origin
                K, t = sc["scene_K"][o, k], sc["scene_t"][o, k]
                u, v = K[0, 0] * t[0] / t[2] + K[0, 2], K[1, 1] * t[1] / t[2] + K[1, 2]
                self.assertTrue(x0 - 1 <= u <= x1 + 1 and y0 - 1 <= v <= y1 + 1)
        np.testing.assert_array_equal(sc["scene_rgb"], ds.make_scenes(2, 2, 96, seed=4)["scene_rgb"])


class PhotoTest(unittest.TestCase):
    """Photographs mixed with the procedural textures (issue 33)."""
    FOLDER = os.path.join(HERE, "photos")

    def test_lists_disjoint_and_small(self):
        files = {s: sorted(glob.glob(os.path.join(self.FOLDER, s, "*.jpg"))) for s in rd.PHOTO_SPLITS}
        self.assertGreaterEqual(len(files["train"]), 10)
        self.assertGreaterEqual(len(files["heldout"]), 5)
        names = {s: {os.path.basename(f) for f in fs} for s, fs in files.items()}
        self.assertFalse(names["train"] & names["heldout"])
        def digest(path):
            with open(path, "rb") as f:
                return hashlib.sha256(f.read()).hexdigest()
        self.assertFalse({digest(f) for f in files["train"]} & {digest(f) for f in files["heldout"]})
        self.assertLess(sum(os.path.getsize(f) for fs in files.values() for f in fs), 2 << 20)  # 210 KB now
        for s in rd.PHOTO_SPLITS:
            imgs = rd.load_photos(self.FOLDER, s)
            self.assertEqual(len(imgs), len(files[s]))
            self.assertTrue(all(max(i.shape[:2]) == 256 and i.min() >= 0 and i.max() <= 1 for i in imgs))
        # a split's own objects from its list, everything around them from the training list
        own, others = ds.photo_lists((self.FOLDER, 0.3), "heldout")
        self.assertIs(own[0], rd.load_photos(self.FOLDER, "heldout"))
        self.assertIs(others[0], rd.load_photos(self.FOLDER, "train"))
        self.assertEqual((own[1], others[1]), (0.3, 0.3))
        self.assertEqual(ds.photo_lists(None, "train"), (ds.NO_PHOTOS, ds.NO_PHOTOS))

    def test_bilinear_exact_on_a_ramp(self):
        ys, xs = np.mgrid[0:7, 0:9].astype(np.float64)
        img = np.stack([xs, ys, 2 * xs - 3 * ys + 1], -1)
        x, y = np.array([0.0, 3.25, 7.9, 4.5]), np.array([0.0, 5.5, 1.1, 5.99])
        np.testing.assert_allclose(rd.bilinear(img, x, y), np.stack([x, y, 2 * x - 3 * y + 1], -1), atol=1e-12)

    def test_photo_texture(self):
        photo = rd.load_photos(self.FOLDER, "train")[0]
        tex = rd.photo_texture(photo, np.random.default_rng(1))
        p = np.random.default_rng(2).normal(size=(500, 3))
        c = tex(p)
        # central projection: points on one ray from the origin share their colour
        np.testing.assert_allclose(tex(2.5 * p), c, atol=1e-6)
        # interpolated photo colours, and the same texture from the same generator state
        self.assertTrue(np.all(c >= photo.min((0, 1)) - 1e-6) and np.all(c <= photo.max((0, 1)) + 1e-6))
        np.testing.assert_array_equal(rd.photo_texture(photo, np.random.default_rng(1))(p), c)
        self.assertGreater(c.std(0).min(), 0.02)  # not one flat colour
        flat = rd.photo_texture(np.full((20, 30, 3), 0.25, np.float32), np.random.default_rng(3))
        np.testing.assert_allclose(flat(p), 0.25, atol=1e-6)

    def test_split_with_photos(self):
        photos = (self.FOLDER, 1.0)
        a = ds.make_split("heldout", 2, 2, 1, 32, seed=5, photos=photos)
        b = ds.make_split("heldout", 2, 2, 1, 32, seed=5, workers=2, photos=photos)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
        plain = ds.make_split("heldout", 2, 2, 1, 32, seed=5)
        self.assertFalse(np.array_equal(a["rgb"], plain["rgb"]))

    def test_deadline_gives_a_prefix(self):
        full = ds.make_split("train", 4, 2, 0, 32, seed=3)
        for workers in (1, 2):
            part = ds.make_split("train", 4, 2, 0, 32, seed=3, workers=workers, deadline=time.time() - 1)
            self.assertEqual(part["rgb"].shape[0], 2)  # at least 2, none started after the deadline
            for k in full:
                np.testing.assert_array_equal(part[k], full[k][:2])


class FrameAndLossTest(unittest.TestCase):
    def test_nemo_frame(self):
        rng = np.random.default_rng(5)
        obj = rd.random_object(rng, rd.TRAIN_TEXTURES)
        v = ds.view(rng, obj, 48)
        A, b = tr.nemo_frame(v["pointmap"], v["modal"], v["R"], v["t"])
        n = v["pointmap"][v["modal"]] @ A.T + b
        np.testing.assert_allclose(n.mean(0), 0, atol=1e-12)
        self.assertAlmostEqual(np.abs(n).max(), 1 / 3, places=12)
        # axes of the anchor camera: A is a positive multiple of its rotation
        s = np.linalg.norm(A[:, 0])
        np.testing.assert_allclose(A / s, v["R"], atol=1e-12)

    def test_dense_losses_match_formulas(self):
        g = torch.Generator().manual_seed(0)
        raw = torch.randn(2, 5, 6, 8, generator=g)
        pts = torch.tanh(torch.randn(2, 5, 6, 3, generator=g))
        gt = {"modal": (torch.rand(2, 5, 6, generator=g) > 0.5).float(), "pointmap": torch.rand(2, 5, 6, 3, generator=g)}
        gt["modal"][1] = 0  # an image without the object: only the uncertain term sees it
        l2d3d, cert, unc = tr.dense_losses(raw, pts, gt)
        C, m = raw[0, ..., 3].double(), gt["modal"][0].bool()
        e = (pts[0].double() - gt["pointmap"][0].double()).norm(dim=-1)
        self.assertAlmostEqual(float(l2d3d), float(((1 + C.exp()) * e)[m].mean()), places=5)
        self.assertAlmostEqual(float(cert), float((1 - torch.tanh(C.exp()))[m].mean()), places=5)
        u0 = torch.tanh(C.exp())[~m].mean()
        u1 = torch.tanh(raw[1, ..., 3].double().exp()).mean()
        self.assertAlmostEqual(float(unc), float((u0 + u1) / 2), places=5)

    def test_mask_loss(self):
        y = torch.zeros(1, 8, 8)
        y[0, 2:6, 2:6] = 1
        good = tr.mask_loss((y * 2 - 1) * 20, y)
        bad = tr.mask_loss(-(y * 2 - 1) * 20, y)
        self.assertLess(float(good), 1e-3)
        # all wrong: dice = 1 - 1 / (48 background + 16 object + 1), bce ~ 20
        self.assertAlmostEqual(float(bad), 1 - 1 / 65 + 20, places=3)

    def test_random_similarity_rotation_range(self):
        rng = np.random.default_rng(0)
        for _ in range(50):
            s, R, t = tr.random_similarity(rng, 30.0)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            self.assertLessEqual(math.degrees(math.acos(min(1.0, (np.trace(R) - 1) / 2))), 30.0 + 1e-9)
            self.assertTrue(0.75 <= s <= 1.25 and np.all(np.abs(t) <= 0.1))
        s, R, t = tr.random_similarity(rng, 0.0, 0.0, 0.0)
        np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
        self.assertEqual((s, float(np.abs(t).max())), (1.0, 0.0))

    def test_lr_schedule(self):
        self.assertAlmostEqual(tr.lr_at(0, 100, 1.0, 10), 0.1)
        self.assertAlmostEqual(tr.lr_at(10, 100, 1.0, 10), 1.0)
        self.assertAlmostEqual(tr.lr_at(100, 100, 1.0, 10), 0.01)
        # --time-schedule: the decay follows the elapsed share of the time where that is further
        self.assertAlmostEqual(tr.lr_at(10, 100, 1.0, 10, time_fraction=0.5), 0.01 + 0.99 * 0.5)
        self.assertAlmostEqual(tr.lr_at(10, 100, 1.0, 10, time_fraction=1.7), 0.01)
        self.assertAlmostEqual(tr.lr_at(55, 100, 1.0, 10, time_fraction=0.1), 0.01 + 0.99 * 0.5)
        self.assertAlmostEqual(tr.lr_at(4, 100, 1.0, 10, time_fraction=0.9), 0.5)  # warm-up by steps


class ModelPathTest(unittest.TestCase):
    """The training forward equals the reference's inference path on the same inputs."""

    def setUp(self):
        torch.manual_seed(0)
        self.arch = tr.small_arch(S=32, patch=8, vit_dim=64, vit_depth=1, d=32)
        self.model = tr.init_model(self.arch, 1).eval()
        g = torch.Generator().manual_seed(2)
        self.templates = torch.rand(3, 32, 32, 3, generator=g)
        self.q = torch.rand(40, 3, generator=g) * 2 - 1

    def test_encoder(self):
        surf, feats = tr.encode_train(self.model, self.templates, self.q)
        ref = self.model.encode(self.templates, self.q)
        torch.testing.assert_close(surf.detach(), ref["surface_points"], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(feats.detach(), ref["features_3d"], rtol=1e-5, atol=1e-5)
        # L_chi reaches the encoder's parameters through the UDF gradient
        tr.surface_loss(surf, torch.zeros_like(surf)).backward()
        self.assertGreater(float(self.model.nemo.nudf.skip_mlp.input_layer.weight.grad.abs().sum()), 0)

    def test_decoder_and_weights_file(self):
        feats = torch.randn(40, 32)
        out = R_.Model.decode.__wrapped__(self.model, self.templates, feats[None].expand(3, -1, -1))
        ref = self.model.decode(self.templates, feats)
        torch.testing.assert_close(out["pts3d"].detach(), ref["pts3d"])
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), "test_train_weights.safetensors")
        tr.save_weights(self.model, path, dtype="F32")
        tensors, meta, _ = tr.st.load(path)
        import json
        arch = R_.Arch.from_weights(json.loads(meta["config"]), {k: v.shape for k, v in tensors.items()})
        self.assertEqual(arch, self.arch)
        os.remove(path)

    def test_sampler(self):
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), "test_train_split.npz")
        np.savez_compressed(path, **ds.make_split("train", 1, 10, 1, 32, seed=1))
        s = tr.Sampler(path).sample(np.random.default_rng(0), 64)
        os.remove(path)
        self.assertEqual(tuple(s["images"].shape), (10, 32, 32, 3))
        self.assertEqual(tuple(s["points"].shape), (64, 3))
        self.assertTrue(float(s["points"].abs().max()) <= 1)
        self.assertTrue(float(s["pointmap"].abs().max()) <= 1)
        self.assertFalse(bool((s["modal"] > s["amodal"]).any()))

    def test_sampler_restricted(self):
        """The diagnosis options: first N objects; view 0 as the anchor; with T = identity and
        no augmentation the anchor is the unchanged view 0, and its visible points are
        centred and span NEMO_EXTENT (the initial NeMO space)."""
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), "test_train_split3.npz")
        split = ds.make_split("train", 2, 10, 1, 32, seed=3)
        np.savez_compressed(path, **split)
        data = tr.Sampler(path, (0.0, 0.0, 0.0), objects=1, fixed_anchor=True, augment=False)
        os.remove(path)
        self.assertEqual(data.objects, 1)
        for k in range(3):
            s = data.sample(np.random.default_rng(k), 16)
            np.testing.assert_allclose(s["images"][0].numpy(), split["rgb"][0, 0] / 255, atol=1e-6)
            vis = s["pointmap"][0][s["modal"][0] > 0].double()
            np.testing.assert_allclose(vis.mean(0).numpy(), 0, atol=1e-6)
            self.assertAlmostEqual(float(vis.abs().max()), tr.NEMO_EXTENT, places=6)

    def test_sampler_frames_agree(self):
        """With the paper's T and a random anchor, every view's visible ground-truth points
        lie on T(surface samples), the NeMO's ground truth: pointmaps and NeMO share a frame."""
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), "test_train_split5.npz")
        np.savez_compressed(path, **ds.make_split("train", 2, 10, 1, 32, seed=5))
        data = tr.Sampler(path, augment=False)
        os.remove(path)
        for k in range(3):
            s = data.sample(np.random.default_rng(k), 16)
            sc, Rt, tt = s["T"]
            surf = sc * s["surface"] @ Rt.T + tt
            for v in range(len(s["images"])):
                vis = s["pointmap"][v][s["modal"][v] > 0]
                if len(vis):
                    self.assertLess(float(torch.cdist(vis, surf).min(1).values.max()), 0.08)

    def test_training_step_reproducible(self):
        """Same seed, same data: two training steps give bit-identical parameters, and the
        step changes them."""
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), "test_train_split2.npz")
        np.savez_compressed(path, **ds.make_split("train", 1, 10, 1, 32, seed=2))
        data = tr.Sampler(path)
        os.remove(path)
        params = []
        for _ in range(2):
            model = tr.init_model(self.arch, 3)
            before = [p.detach().clone() for p in model.parameters()]
            opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
            batch = [data.sample(np.random.default_rng(np.random.SeedSequence([0, 0])), 32)]
            L = tr.step_losses(model, batch)
            self.assertTrue(all(bool(torch.isfinite(v)) for v in L.values()))
            L["total"].backward()
            opt.step()
            params.append([p.detach().clone() for p in model.parameters()])
        for a, b in zip(*params):
            self.assertTrue(torch.equal(a, b))
        self.assertTrue(any(not torch.equal(a, b) for a, b in zip(before, params[0])))


class PretrainTest(unittest.TestCase):
    def test_token_points(self):
        """Per-token mean of the object pixels' points; tokens under the cover share are
        invalid."""
        P, S = 4, 8
        pm = np.arange(S * S * 3, dtype=np.float64).reshape(S, S, 3)
        modal = np.zeros((S, S), bool)
        modal[0:4, 0:4] = True          # token 0: full
        modal[0:2, 4:6] = True          # token 1: 4 of 16 pixels, exactly the 25 % cover
        modal[4, 4] = True              # token 3: 1 of 16, too few
        pts, valid = pb.token_points(pm, modal, P)
        np.testing.assert_array_equal(valid, [True, True, False, False])
        np.testing.assert_allclose(pts[0], pm[0:4, 0:4].reshape(-1, 3).mean(0))
        np.testing.assert_allclose(pts[1], pm[0:2, 4:6].reshape(-1, 3).mean(0))

    def test_correspondences(self):
        """View b's tokens are a shuffled, slightly moved copy of view a's; one token of a is
        far from every token of b: every other token finds its copy, that one has none."""
        rng = np.random.default_rng(0)
        g2 = 16
        grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0), [0.0]), -1).reshape(g2, 3)
        perm = rng.permutation(g2)
        pts_b = grid[perm] + rng.uniform(-0.1, 0.1, (g2, 3))
        pts_a = grid.copy()
        pts_a[5] += 100
        valid = np.ones(g2, bool)
        t = pb.correspondences(pts_a, valid, pts_b, valid)
        expect = np.argsort(perm)
        expect[5] = -1
        np.testing.assert_array_equal(t, expect)
        none = pb.correspondences(pts_a, np.zeros(g2, bool), pts_b, valid)
        self.assertTrue((none == -1).all())

    def test_frozen_backbone(self):
        """train.py --backbone: the loaded weights are used and stay fixed through a step;
        a file with other keys is refused."""
        arch = tr.small_arch(S=32, patch=8, vit_dim=64, vit_depth=1, d=64)
        state = {k: v for k, v in tr.init_model(arch, 5).state_dict().items() if k.startswith("backbone.")}
        model = tr.init_model(arch, 6)
        tr.freeze_backbone(model, state)
        for k, v in model.state_dict().items():
            if k in state:
                self.assertTrue(torch.equal(v, state[k]))
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), "test_train_split4.npz")
        np.savez_compressed(path, **ds.make_split("train", 1, 10, 1, 32, seed=4))
        data = tr.Sampler(path)
        os.remove(path)
        tr.step_losses(model, [data.sample(np.random.default_rng(0), 32)])["total"].backward()
        opt.step()
        for k, v in model.state_dict().items():
            if k in state:
                self.assertTrue(torch.equal(v, state[k]))
        with self.assertRaises(SystemExit):
            tr.freeze_backbone(model, {k: v for k, v in state.items() if "blocks" not in k})


class AlignTest(unittest.TestCase):
    def test_recovers_known_correction(self):
        """Estimates made in a frame rotated, offset and scaled from the truth: the fitted
        correction maps them back (rotation < 0.1 deg, translation < 1e-3)."""
        rng = np.random.default_rng(0)
        Rc, tc, s = rd.random_rotation(rng), np.array([0.05, -0.1, 0.02]), 4.0
        est, gt = [], []
        for _ in range(5):
            G = np.eye(4)
            G[:3, :3], G[:3, 3] = rd.random_rotation(rng), rng.uniform(-1, 1, 3) + [0, 0, 5]
            E = np.eye(4)  # inverse of the model: R_est = G R_c^T, t_est = g / s - R_est t_c
            E[:3, :3] = G[:3, :3] @ Rc.T
            E[:3, 3] = G[:3, 3] / s - E[:3, :3] @ tc
            est.append(E)
            gt.append(G)
        corr = ev.align(est, gt)
        for E, G in zip(est, gt):
            P = corr(E)
            self.assertLess(ev.rot_angle(P[:3, :3], G[:3, :3]), 0.1)
            self.assertLess(np.linalg.norm(P[:3, 3] - G[:3, 3]), 1e-3)


class ReferencePoseTest(unittest.TestCase):
    def test_exact_pointmap_gives_the_pose(self):
        """The ground-truth object points of a rendered view as pts3d, confident on the
        object: the engine's PnP, as reference_pose does it, finds the view's pose."""
        rng = np.random.default_rng(7)
        v = ds.view(rng, rd.random_object(rng, rd.TRAIN_TEXTURES), 64)
        conf = np.where(v["amodal"], 2.0, 1.0).astype(np.float32)
        T, why = ev.reference_pose(v["pointmap"].astype(np.float32), conf, v["K"], 1.2)
        self.assertEqual(why, "")
        self.assertLess(ev.rot_angle(T[:3, :3], v["R"]), 0.05)
        self.assertLess(np.linalg.norm(T[:3, 3] - v["t"]), 1e-3 * np.linalg.norm(v["t"]))
        few = np.full_like(conf, 1.0)
        few[:10, :10] = 2.0  # 100 confident pixels < 256
        self.assertEqual(ev.reference_pose(v["pointmap"].astype(np.float32), few, v["K"], 1.2),
                         (None, "too few confident points"))


class DeviceTest(unittest.TestCase):
    """--device, --amp and the batched encoder, on the CPU (and on CUDA where there is one)."""

    @classmethod
    def setUpClass(cls):
        cls.arch = tr.small_arch(S=32, patch=8, vit_dim=64, vit_depth=1, d=64)
        path = os.path.join(tempfile.gettempdir(), "test_train_device.npz")
        np.savez_compressed(path, **ds.make_split("train", 2, 10, 1, 32, seed=6))
        cls.data = tr.Sampler(path)
        os.remove(path)

    def test_resolve_device(self):
        self.assertEqual(rt.resolve_device("cpu"), torch.device("cpu"))
        self.assertEqual(rt.resolve_device("auto").type, "cuda" if torch.cuda.is_available() else "cpu")
        import contextlib
        import io
        for bad in ("cuda:x", "tpu", "cuda:99"):
            err = io.StringIO()
            with self.assertRaises(SystemExit) as e, contextlib.redirect_stderr(err):
                rt.resolve_device(bad)
            self.assertEqual(e.exception.code, 2)
            self.assertEqual(len(err.getvalue().strip().splitlines()), 1)

    @unittest.skipIf(torch.cuda.is_available(), "CUDA is available here")
    def test_cuda_unavailable_one_line_exit_2(self):
        """Each script asked for CUDA where there is none: exit code 2 and one line, before
        touching its (here nonexistent) input files."""
        cmds = [["train.py", "--data", "none.npz", "--out", "none", "--device", "cuda"],
                ["pretrain_backbone.py", "--data", "none.npz", "--out", "none.pt", "--device", "cuda:0"],
                ["evaluate.py", "--weights", "w", "--data", "d", "--nemo-bin", "b", "--out", "o", "--device", "cuda"],
                ["train.py", "--data", "none.npz", "--out", "none", "--device", "gpu"]]
        procs = [subprocess.Popen([sys.executable, os.path.join(HERE, c[0]), *c[1:]], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for c in cmds]
        for c, p in zip(cmds, procs):
            out, err = p.communicate(timeout=120)
            self.assertEqual(p.returncode, 2, (c, err))
            self.assertEqual(len(err.strip().splitlines()), 1, err)
            self.assertNotIn("Traceback", err)
            self.assertIn(f"--device {c[-1]}", err)
            if c[-1] != "gpu":
                self.assertIn("CUDA is not available", err)

    def test_batched_encoder(self):
        """encode_train_batch on two objects = encode_train on each."""
        model = tr.init_model(self.arch, 1)
        b = tr.collate([self.data.sample(np.random.default_rng(k), 24) for k in range(2)])
        surf, feats = tr.encode_train_batch(model, b["images"][:, :tr.TEMPLATES], b["points"])
        for k in range(2):
            s1, f1 = tr.encode_train(model, b["images"][k, :tr.TEMPLATES], b["points"][k])
            torch.testing.assert_close(surf[k], s1, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(feats[k], f1, rtol=1e-5, atol=1e-5)

    def _step(self, device, amp):
        model = tr.init_model(self.arch, 2).to(device)
        batch = rt.to_device(tr.collate([self.data.sample(np.random.default_rng(0), 24)]), device)
        L = tr.step_losses(model, batch, amp)
        L["total"].backward()
        return {k: float(v) for k, v in L.items()}, model

    def test_amp_bf16_cpu(self):
        """bf16 autocast runs a step on the CPU; its losses are near float32's; the encoder's
        surface points (UDF gradient) stay float32 under autocast."""
        cpu = torch.device("cpu")
        f32, _ = self._step(cpu, "off")
        b16, model = self._step(cpu, "bf16")
        for k in f32:
            self.assertTrue(math.isfinite(b16[k]), k)
            self.assertAlmostEqual(b16[k], f32[k], delta=0.05 * abs(f32[k]) + 0.02, msg=k)
        self.assertGreater(float(model.nemo.nudf.skip_mlp.input_layer.weight.grad.abs().sum()), 0)
        b = tr.collate([self.data.sample(np.random.default_rng(0), 8)])
        with rt.autocast(cpu, "bf16"):
            surf, feats = tr.encode_train_batch(model, b["images"][:, :tr.TEMPLATES], b["points"], "bf16")
        self.assertEqual((surf.dtype, feats.dtype), (torch.float32, torch.float32))

    @unittest.skipUnless(torch.cuda.is_available(), "no CUDA here")
    def test_cuda_step_matches_cpu(self):
        cpu, _ = self._step(torch.device("cpu"), "off")
        gpu, _ = self._step(torch.device("cuda"), "off")
        b16, _ = self._step(torch.device("cuda"), "bf16")
        for k in cpu:
            self.assertAlmostEqual(gpu[k], cpu[k], delta=1e-3 * abs(cpu[k]) + 1e-4, msg=k)
            self.assertTrue(math.isfinite(b16[k]), k)

    def test_reference_side_of_evaluate(self):
        """evaluate.engine_vs_reference on --device cpu, against files written from the
        reference itself: every difference is 0."""
        model = tr.init_model(self.arch, 3).eval()
        d = tempfile.mkdtemp()
        w, n, o = (os.path.join(d, x) for x in ("m.safetensors", "o.nemo", "out.safetensors"))
        tr.save_weights(model, w, dtype="F32")
        W = tr.st.load(w)[0]
        model.load_state_dict(W)
        imgs = (self.data.d["rgb"][0, :7]).astype(np.float64)
        x = torch.tensor(imgs / 255.0, dtype=torch.float32)
        enc = model.encode(x[:5], torch.rand(32, 3) * 2 - 1)
        tr.st.save(n, {k: enc[k].contiguous() for k in ("sample_points", "surface_points", "features_3d_updated")})
        dec = model.decode(x, enc["features_3d_updated"])
        tr.st.save(o, {k: dec[k].contiguous() for k in ("pts3d", "conf", "mask", "mask_full")})
        diff = ev.engine_vs_reference(w, n, o, self.data.d["rgb"][0, :7], torch.device("cpu"))
        for f in (w, n, o):
            os.remove(f)
        os.rmdir(d)
        self.assertEqual(max(diff.values()), 0.0, diff)


class ResumeTest(unittest.TestCase):
    """Checkpoints: k + m steps in one run and k steps, checkpoint, --resume, m steps give
    bit-identical weights on the CPU, with and without data workers (k = m = 1: short; one
    resumed step already carries model, AdamW moments and step count, schedule and data)."""

    @classmethod
    def setUpClass(cls):
        cls.dir = tempfile.mkdtemp(prefix="test_train_resume")
        cls.data = os.path.join(cls.dir, "split.npz")
        np.savez_compressed(cls.data, **ds.make_split("train", 2, 10, 1, 32, seed=8))

    @classmethod
    def tearDownClass(cls):
        import shutil
        shutil.rmtree(cls.dir, ignore_errors=True)

    def _train(self, out, *extra):
        args = ["--data", self.data, "--out", os.path.join(self.dir, out), "--steps", "2", "--warmup", "2",
                "--batch", "1", "--points", "8", "--vit-depth", "1", "--threads", "1", "--log-every", "1",
                "--save-every", "100", "--no-plot", "--device", "cpu", *extra]
        tr.main(args)
        return torch.load(os.path.join(self.dir, out, "checkpoint.pt"))

    def test_train_resume_exact(self):
        ref = self._train("once")
        for workers in ("0", "2"):
            out = "split" + workers
            half = self._train(out, "--stop-after", "1", "--workers", workers)
            self.assertEqual(half["step"], 1)
            self.assertFalse(all(torch.equal(v, half["model"][k]) for k, v in ref["model"].items()))
            full = self._train(out, "--resume", "--workers", workers)
            self.assertEqual(full["step"], 2)
            for k, v in ref["model"].items():
                self.assertTrue(torch.equal(v, full["model"][k]), (workers, k))
            self.assertEqual([r["total"] for r in ref["rows"]], [r["total"] for r in full["rows"]])
        # a resume with a different schedule is refused; a shipping copy has no optimizer
        with self.assertRaises(SystemExit):
            tr.main(["--data", self.data, "--out", os.path.join(self.dir, "once"), "--steps", "3", "--resume",
                     "--vit-depth", "1", "--points", "8", "--batch", "1", "--warmup", "2", "--no-plot"])
        src, dst = os.path.join(self.dir, "once", "checkpoint.pt"), os.path.join(self.dir, "ship.pt")
        rt.strip_optimizer(src, dst)
        self.assertNotIn("opt", torch.load(dst))
        self.assertLess(os.path.getsize(dst), 0.5 * os.path.getsize(src))

    def test_pretrain_resume_exact(self):
        d = ds.make_split("train", 2, 4, 0, 32, seed=9)
        path = os.path.join(self.dir, "pairs.npz")
        np.savez_compressed(path, **d)
        common = ["--data", path, "--steps", "3", "--pairs", "2", "--vit-depth", "1", "--log-every", "1",
                  "--warmup", "2", "--device", "cpu"]
        ref = os.path.join(self.dir, "bb_once.pt")
        pb.main(common + ["--out", ref])
        for workers in ("0", "2"):
            out = os.path.join(self.dir, f"bb_split{workers}.pt")
            pb.main(common + ["--out", out, "--stop-after", "2", "--workers", workers])
            pb.main(common + ["--out", out, "--resume", "--workers", workers])
            a, b = torch.load(ref), torch.load(out)
            self.assertEqual(set(a), set(b))
            for k in a:
                self.assertTrue(torch.equal(a[k], b[k]), (workers, k))


if __name__ == "__main__":
    unittest.main()
