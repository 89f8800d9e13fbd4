#!/usr/bin/python3
"""The reference's state_dict (names, shapes, order) matches the committed keys.txt, and the
published model's naming conventions hold (shared point encoder twice, unused stored
tensors, BatchNorm buffers, refinenet4 without resConfUnit1, published default widths)."""
import os
import sys
import unittest

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_golden as G  # noqa: E402
import nemo_ref as R  # noqa: E402


def read_keys(path):
    out = []
    for line in open(path):
        name, shape = line.split()
        out.append((name, tuple(int(s) for s in shape.strip("[]").split(",") if s)))
    return out


class Keys(unittest.TestCase):
    def test_state_dict_matches_keys_txt(self):
        for name, spec in G.MODELS.items():
            with self.subTest(model=name):
                model = R.Model(spec["arch"])
                self.assertEqual(R.key_shapes(model), read_keys(os.path.join(G.GOLDEN, name, "keys.txt")))

    def test_conventions(self):
        a = G.MODELS["prenorm_bnout"]["arch"]
        sd = R.Model(a).state_dict()
        pe = [k for k in sd if k.startswith("point_encoder.")]
        self.assertTrue(pe)
        for k in pe:
            self.assertIn("nemo." + k, sd)
        for k in ("backbone.mask_token", "nemo.cross_view_encoder.pixel_emb", "nemo.cross_view_encoder.cam_emb",
                  "backbone_out.out_conv.1.running_var", "backbone_out.out_conv.7.num_batches_tracked"):
            self.assertIn(k, sd)
        self.assertEqual(sd["backbone_out.out_conv.1.num_batches_tracked"].dtype, torch.int64)
        self.assertEqual(tuple(sd["backbone_out.out_conv.4.num_batches_tracked"].shape), ())
        dpt = "dense_xyz_mapping.regression_head.dpt."
        self.assertFalse(any(k.startswith(dpt + "scratch.refinenet4.resConfUnit1") for k in sd))
        self.assertIn(dpt + "scratch.refinenet3.resConfUnit1.conv1.bias", sd)
        self.assertFalse(any("layer_rn" in k or "postprocess" in k for k in sd))
        self.assertNotIn(dpt + "scratch.layer1_rn.bias", sd)
        # no backbone_out block when the widths match
        sd_a = R.Model(G.MODELS["postnorm_posenc"]["arch"]).state_dict()
        self.assertFalse(any(k.startswith("backbone_out.") for k in sd_a))

    def test_published_shapes(self):
        # The default Arch is the published vitb14 model (widths fixed by the published code).
        a = R.Arch()
        m = R.Model(a)
        sd = {k: tuple(v.shape) for k, v in m.state_dict().items()}
        dpt = "dense_xyz_mapping.regression_head.dpt."
        expect = {
            "backbone.pos_embed": (1, 1370, 768), "backbone.cls_token": (1, 1, 768),
            "backbone.mask_token": (1, 768), "backbone.patch_embed.proj.weight": (768, 3, 14, 14),
            "backbone.blocks.11.attn.qkv.weight": (2304, 768), "backbone.blocks.11.ls2.gamma": (768,),
            "backbone.blocks.11.mlp.fc1.weight": (3072, 768),
            "point_encoder.skip_mlp.input_layer.weight": (128, 36),
            "point_encoder.skip_mlp.hidden_layers.7.1.weight": (128,),
            "point_encoder.skip_mlp.output_layer.weight": (768, 128),
            "nemo.nudf.skip_mlp.hidden_layers.15.0.weight": (512, 512),
            "nemo.nudf.skip_mlp.output_layer.weight": (1, 512),
            "nemo.cross_view_encoder.pixel_emb": (1, 768, 16, 16),
            "nemo.cross_view_encoder.cam_emb": (32, 768, 1, 1),
            "nemo.cross_view_encoder.transformers_cross.0.multihead_attn.in_proj_weight": (2304, 768),
            "nemo.cross_view_encoder.transformers_cross.0.norm3.weight": (768,),
            "nemo.lifting.decoder_layer.1.linear1.weight": (3072, 768),
            "dense_xyz_mapping.decoder.0.norm3.bias": (768,),
            dpt + "act_1_prescale.1.weight": (768, 768, 4, 4), dpt + "act_2_prescale.1.weight": (768, 768, 2, 2),
            dpt + "act_4_prescale.1.weight": (768, 768, 3, 3), dpt + "scratch.layer4_rn.weight": (256, 768, 3, 3),
            dpt + "scratch.refinenet1.out_conv.weight": (256, 256, 1, 1),
            dpt + "head.0.weight": (128, 256, 3, 3), dpt + "head.2.weight": (32, 128, 3, 3),
            dpt + "head.4.weight": (8, 32, 1, 1), dpt + "patch_linear.weight": (8 * 14 * 14, 8 * 16 * 16),
        }
        for k, s in expect.items():
            self.assertEqual(sd.get(k), s, k)
        self.assertFalse(any(k.startswith("backbone_out.") for k in sd))
        self.assertFalse(any(k.startswith("backbone.register_tokens") for k in sd))

    def test_arch_from_weights_round_trip(self):
        for name, spec in G.MODELS.items():
            a = spec["arch"]
            shapes = dict(R.key_shapes(R.Model(a)))
            self.assertEqual(R.Arch.from_weights(a.config(), shapes), a, name)


if __name__ == "__main__":
    unittest.main()
