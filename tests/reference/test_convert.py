#!/usr/bin/python3
"""weights/convert_checkpoint.py on checkpoints written in exactly the published layout
(Lightning dict, `model.` prefix, OmegaConf config), on a published-style NeMO.pt, and its
one-line failure on bad inputs."""
import contextlib
import io
import os
import subprocess
import sys
import tempfile
import unittest

import torch
from omegaconf import OmegaConf

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, "weights"))
import convert_checkpoint as C  # noqa: E402
import make_golden as G  # noqa: E402
import nemo_ref as R  # noqa: E402
import safetensors_io as st  # noqa: E402

CONVERTER = os.path.join(ROOT, "weights", "convert_checkpoint.py")


def read_bytes(path):
    with open(path, "rb") as f:
        return f.read()


def lightning_checkpoint(model, arch):
    """The published checkpoint layout: Lightning dict, `model.` prefix, DictConfig."""
    return {"epoch": 7, "global_step": 1234, "pytorch-lightning_version": "2.1.3",
            "state_dict": {"model." + k: v.clone() for k, v in model.state_dict().items()},
            "hyper_parameters": {"config": OmegaConf.create(arch.config())},
            "optimizer_states": [], "lr_schedulers": []}


class Convert(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        # The committed golden models and inputs (not a fresh G.build, whose calibrated bf16
        # weights could differ by a rounding step on another BLAS).
        cls.models = {}
        for name in G.MODELS:
            d = os.path.join(G.GOLDEN, name)
            inp, _, _ = st.load(os.path.join(d, "inputs.safetensors"))
            cls.models[name] = (G.model_from_file(os.path.join(d, "model.safetensors")), inp)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def path(self, name):
        return os.path.join(self.tmp.name, name)

    def run_main(self, *args):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = C.main([str(a) for a in args])
        return rc, err.getvalue()

    def save_ckpt(self, ckpt, name="in.pth"):
        p = self.path(name)
        torch.save(ckpt, p)
        return p

    def test_bf16_conversion_equals_golden_model_file(self):
        for name, (model, _) in self.models.items():
            with self.subTest(model=name):
                ckpt = lightning_checkpoint(model, G.MODELS[name]["arch"])
                out = self.path(f"{name}.safetensors")
                rc, err = self.run_main(self.save_ckpt(ckpt), out, "--dtype", "bf16")
                self.assertEqual(rc, 0, err)
                # The golden file (make_golden.py writes it without checkpoint_id) plus the
                # converter's checkpoint_id, byte for byte.
                golden = os.path.join(G.GOLDEN, name, "model.safetensors")
                tensors, meta, dts = st.load(golden)
                cid = st.load(out)[1]["checkpoint_id"]
                want = self.path(f"{name}.want.safetensors")
                st.save(want, tensors, dtypes=dts, metadata={**meta, "checkpoint_id": cid})
                self.assertEqual(read_bytes(out), read_bytes(want))

    def test_checkpoint_id_is_shared_by_every_dtype(self):
        ids = {}
        for name, (model, _) in self.models.items():
            p = self.save_ckpt(lightning_checkpoint(model, G.MODELS[name]["arch"]), f"{name}.pth")
            for dtype in ("f32", "bf16", "f16"):
                out = self.path(f"{name}.{dtype}.safetensors")
                rc, err = self.run_main(p, out, "--dtype", dtype)
                self.assertEqual(rc, 0, err)
                ids[name, dtype] = st.load(out)[1]["checkpoint_id"]
        for name in self.models:
            with self.subTest(model=name):
                cid = ids[name, "f32"]
                self.assertRegex(cid, r"^[0-9a-f]{32}$")
                self.assertEqual({ids[name, d] for d in ("f32", "bf16", "f16")}, {cid})
        self.assertEqual(len({ids[name, "f32"] for name in self.models}), len(self.models))
        # Any changed value or config changes it; the order of the state dict does not.
        name = next(iter(self.models))
        model, _ = self.models[name]
        ckpt = lightning_checkpoint(model, G.MODELS[name]["arch"])
        sd = ckpt["state_dict"]
        tensors = [(k[len("model."):], v.float()) for k, v in sd.items()]
        text = C.config_json(G.MODELS[name]["arch"].config())
        base = C.checkpoint_id(tensors, text)
        self.assertEqual(base, ids[name, "f32"])
        self.assertEqual(C.checkpoint_id(list(reversed(tensors)), text), base)
        bumped = [(k, v.clone()) for k, v in tensors]
        bumped[0][1].view(-1)[0] += 1e-3
        self.assertNotEqual(C.checkpoint_id(bumped, text), base)
        self.assertNotEqual(C.checkpoint_id(tensors, text + " "), base)

    def test_f32_conversion_reproduces_reference(self):
        name = "prenorm_bnout"
        model, inp = self.models[name]
        ckpt = lightning_checkpoint(model, G.MODELS[name]["arch"])
        out = self.path("f32.safetensors")
        rc, err = self.run_main(self.save_ckpt(ckpt), out, "--dtype", "f32")
        self.assertEqual(rc, 0, err)
        tensors, meta, dts = st.load(out)
        self.assertEqual(meta["format"], "nemo-model")
        self.assertEqual(set(dts.values()), {"F32"})
        sd = model.state_dict()
        self.assertEqual(list(tensors), list(sd))
        for k, v in sd.items():
            self.assertTrue(torch.equal(tensors[k], v.float()), k)
        cfg = __import__("json").loads(meta["config"])
        self.assertEqual(cfg["model"]["dpt_depth_mode"], ["square", "-inf", "inf"])
        # A model rebuilt from the file alone (widths from shapes) gives the golden numbers.
        arch = R.Arch.from_weights(cfg, {k: v.shape for k, v in tensors.items()})
        again = R.Model(arch).eval()
        again.load_state_dict(tensors)
        enc = again.encode(inp["template_images"], inp["sample_points"])
        golden, _, _ = st.load(os.path.join(G.GOLDEN, name, "encoder.safetensors"))
        # Within the bounds of make_golden.py --check, which any correct BLAS meets.
        for k in ("backbone_out", "features_3d", "distances", "gradients_raw", "features_3d_updated"):
            e = G.rel_error(enc[k], golden[k])
            self.assertLessEqual(e, G.CHECK_BOUND_ILL_CONDITIONED.get(k, G.CHECK_BOUND), k)

    def expect_failure(self, ckpt_or_path, phrase, *extra):
        p = ckpt_or_path if isinstance(ckpt_or_path, str) else self.save_ckpt(ckpt_or_path, "bad.pth")
        out = self.path("bad.safetensors")
        if os.path.exists(out):
            os.unlink(out)
        rc, err = self.run_main(p, out, *extra)
        self.assertEqual(rc, 1, err)
        lines = err.strip().splitlines()
        self.assertEqual(len(lines), 1, err)
        self.assertTrue(lines[0].startswith("convert_checkpoint: "), err)
        self.assertIn(phrase, lines[0])
        self.assertFalse(os.path.exists(out))

    def test_failures(self):
        name = "postnorm_posenc"
        model, _ = self.models[name]
        arch = G.MODELS[name]["arch"]
        good = lambda: lightning_checkpoint(model, arch)  # noqa: E731

        c = good()
        c["state_dict"] = {k[len("model."):]: v for k, v in c["state_dict"].items()}
        self.expect_failure(c, "lacks the 'model.' prefix on all")
        c = good()
        del c["hyper_parameters"]["config"].model.norm_first
        self.expect_failure(c, "config lacks model.norm_first")
        c = good()
        c["hyper_parameters"]["config"].model.use_flash_attn = True
        self.expect_failure(c, "use_flash_attn")
        c = good()
        c["hyper_parameters"]["config"].model.decoder_layers = 3
        self.expect_failure(c, "config decoder_layers = 3")
        c = good()
        c["state_dict"]["model.nemo.nudf.skip_mlp.output_layer.bias"][0] = float("nan")
        self.expect_failure(c, "nemo.nudf.skip_mlp.output_layer.bias holds non-finite values")
        c = good()
        c["state_dict"]["model.nemo.point_encoder.skip_mlp.input_layer.bias"] += 1
        self.expect_failure(c, "point encoder is shared")
        c = good()
        del c["state_dict"]["model.dense_xyz_mapping.regression_head.dpt.head.4.weight"]
        self.expect_failure(c, "lacks tensor dense_xyz_mapping.regression_head.dpt.head.4.weight")
        c = good()
        c["hyper_parameters"]["config"].model.patch_size = 14
        self.expect_failure(c, "patch_size")
        c = good()
        c["state_dict"]["model.backbone.pos_embed"] = torch.ones(1000) * 1e6
        self.expect_failure(c, "backbone.pos_embed has shape")
        c = good()
        c["state_dict"]["model.backbone.cls_token"] = c["state_dict"]["model.backbone.cls_token"] * 0 + 1e5
        self.expect_failure(c, "beyond the f16 range", "--dtype", "f16")
        self.expect_failure([1, 2, 3], "holds a list")
        junk = self.path("junk.pth")
        with open(junk, "wb") as f:
            f.write(b"\x00not a pickle at all" * 10)
        self.expect_failure(junk, "cannot read")
        self.expect_failure(self.path("missing.pth"), "cannot read")
        self.expect_failure({"epoch": 1}, "neither a Lightning checkpoint")

    def test_cli_exit_status(self):
        p = self.save_ckpt({"state_dict": {"x": torch.ones(1)}, "hyper_parameters": {"config": {}}}, "cli.pth")
        r = subprocess.run([sys.executable, CONVERTER, p, self.path("cli.safetensors")],
                           capture_output=True, text=True)
        self.assertEqual(r.returncode, 1)
        self.assertEqual(len(r.stderr.strip().splitlines()), 1, r.stderr)
        self.assertIn("lacks the 'model.' prefix", r.stderr)

    def test_nemo_object(self):
        name = "postnorm_posenc"
        model, inp = self.models[name]
        enc = model.encode(inp["template_images"], inp["sample_points"])
        # The published NeMO.pt: batched [1,n,c] tensors, features_3d_updated with a graph,
        # scale_factor set to None by the examples.
        nemo = {k: v[None].clone() for k, v in model.nemo_object(enc).items()}
        nemo["features_3d_updated"] = nemo["features_3d_updated"].requires_grad_(True) * 1.0
        nemo["scale_factor"] = None
        p = self.path("NeMO.pt")
        torch.save(nemo, p)
        out = self.path("obj.nemo")
        rc, err = self.run_main(p, out, "--fingerprint", "0123456789abcdef", "--num-templates", 3,
                                "--image-size", 32)
        self.assertEqual(rc, 0, err)
        tensors, meta, _ = st.load(out)
        self.assertEqual(meta, {"format": "nemo-object", "version": "1", "model_fingerprint": "0123456789abcdef",
                                "num_templates": "3", "image_size": "32"})
        self.assertEqual(list(tensors), list(C.NEMO_KEYS))
        for k in C.NEMO_KEYS:
            self.assertTrue(torch.equal(tensors[k], enc[k]), k)
        nemo["scale_factor"] = 0.25
        torch.save(nemo, p)
        # nemo info refuses a NeMO of 0 templates: the converter asks for the count instead.
        rc, err = self.run_main(p, out)
        self.assertEqual(rc, 1)
        self.assertIn("give --num-templates N", err)
        rc, err = self.run_main(p, out, "--num-templates", 1)
        self.assertEqual(rc, 0, err)
        _, meta, _ = st.load(out)
        self.assertEqual((meta["scale_factor"], meta["model_fingerprint"]), ("0.25", "unknown"))
        bad = dict(nemo, distances=torch.cat([nemo["distances"]] * 2))
        self.expect_failure(bad, "batch of 2 NeMOs")
        bad = dict(nemo, colors=torch.ones(1))
        self.expect_failure(bad, "unexpected entries ['colors']")
        bad = dict(nemo, gradients=nemo["gradients"][:, :5])
        self.expect_failure(bad, "gradients has shape [5,3]")


if __name__ == "__main__":
    unittest.main()
