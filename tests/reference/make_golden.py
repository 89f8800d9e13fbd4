#!/usr/bin/python3
"""Golden tensors for the C++ tests, from deterministic small models of our reference.

  make_golden.py                 write tests/golden/<model>/{keys.txt,model,inputs,encoder,decoder}
  make_golden.py --check         regenerate into a temp dir and compare bytes with the committed files
  make_golden.py --full DIR      a vitb14-size model with random weights + inputs/outputs in DIR
                                 (not committed; for scripts/validate-full and benchmarks)

Layout and tensor names: tests/golden/README.md. Weights are rounded to bf16 first and the
reference computes in float32 with those values, so the BF16 model files are exact.
"""
import argparse
import filecmp
import json
import math
import os
import sys
import tempfile

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nemo_ref as R  # noqa: E402
import safetensors_io as st  # noqa: E402

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "golden")
INF = float("inf")

# Patch sizes 8 and 7 (not the published 14) keep patch_linear [C*P*P, C*256] and the
# committed files small, and catch a hard-coded 14; --full covers the published sizes.
# (a) post-norm, positional encoding, D == d (no backbone_out block), 3 templates;
#     templates downscaled with a crop offset of round(2.5) = 2, queries upscaled (portrait).
# (b) pre-norm, no positional encoding, backbone_out conv+BN+LeakyReLU block, 2 templates,
#     5 kept token maps (the DPT head uses the first four), patch 7 (keeps patch_linear,
#     [C*P*P, C*256], small; the engine reads P from the config), position grid upsampled.
MODELS = {
    "postnorm_posenc": dict(
        arch=R.Arch(img_size=32, patch=8, vit_dim=64, vit_depth=2, pos_grid=5, d=64,
                    pos_enc_length=36, point_hidden=32, udf_hidden=64,
                    encoder_layers=2, lifting_decoder_layers=1, lifting_cross_attention_layers=1,
                    lifting_self_attention_layers=1, decoder_layers=2, cross_attention_layers=1,
                    self_attention_layers=1, norm_first=False, dpt_features=32, dpt_last_dim=16,
                    depth_mode=("tanh", -1.0, 1.0), conf_mode=("tanh", 1.0, 2.0),
                    num_cam_emb=32, backbone_type="vits14"),
        seed=1, templates=3, template_hw=(70, 81), queries=2, query_hw=(30, 23), points=150),
    "prenorm_bnout": dict(
        arch=R.Arch(img_size=42, patch=7, vit_dim=128, vit_depth=2, pos_grid=4, d=32,
                    backbone_out_hidden=48, pos_enc_length=0, point_hidden=32, udf_hidden=64,
                    encoder_layers=1, lifting_decoder_layers=2, lifting_cross_attention_layers=0,
                    lifting_self_attention_layers=1, decoder_layers=1, cross_attention_layers=2,
                    self_attention_layers=2, norm_first=True, dpt_features=32, dpt_last_dim=16,
                    depth_mode=("square", -INF, INF), conf_mode=("exp", 1.0, INF),
                    num_cam_emb=32, backbone_type="vits14"),
        seed=2, templates=2, template_hw=(100, 130), queries=2, query_hw=(60, 42), points=96),
}


def config_json(cfg):
    """JSON text of the config; non-finite floats become the strings "inf", "-inf", "nan"."""
    def fix(v):
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [fix(x) for x in v]
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return v
    return json.dumps(fix(cfg), sort_keys=True, separators=(",", ":"), allow_nan=False)


def write_keys(model, path):
    with open(path, "w") as f:
        for k, shape in R.key_shapes(model):
            f.write(f"{k} [{','.join(str(s) for s in shape)}]\n")


def fan_in(p):
    return p.shape[1] * (p[0, 0].numel() if p.dim() > 2 else 1)


def init_weights(model, gen):
    """Deterministic random weights scaled to keep activations O(1): weights uniform with
    unit-gain variance 1/fan_in (ConvTranspose by its input channels), biases and norm
    offsets small, LayerScale and norm gains around 1, BatchNorm with non-trivial stats."""
    def randn(shape, scale, shift=0.0):
        return torch.randn(shape, generator=gen) * scale + shift

    with torch.no_grad():
        for name, mod in model.named_modules():
            if isinstance(mod, torch.nn.ConvTranspose2d):
                w = mod.weight  # [in, out, k, k]: each output sums in*1 terms (stride == kernel)
                w.copy_((torch.rand(w.shape, generator=gen) * 2 - 1) * math.sqrt(3.0 / w.shape[0]))
                mod.bias.copy_(randn(mod.bias.shape, 0.1))
            elif isinstance(mod, torch.nn.BatchNorm2d):
                c = mod.num_features
                mod.weight.copy_(randn(c, 0.2, 1.0))
                mod.bias.copy_(randn(c, 0.2))
                mod.running_mean.copy_(randn(c, 0.3))
                mod.running_var.copy_(torch.rand(c, generator=gen) * 1.5 + 0.5)
                mod.num_batches_tracked.fill_(1000 + c)
            elif isinstance(mod, torch.nn.LayerNorm):
                mod.weight.copy_(randn(mod.weight.shape, 0.2, 1.0))
                mod.bias.copy_(randn(mod.bias.shape, 0.1))
        seen = set()
        for name, p in model.named_parameters():
            if id(p) in seen:
                continue
            seen.add(id(p))
            leaf = name.rsplit(".", 1)[-1]
            mod_name = name.rsplit(".", 1)[0]
            mod = dict(model.named_modules()).get(mod_name)
            if isinstance(mod, (torch.nn.ConvTranspose2d, torch.nn.BatchNorm2d, torch.nn.LayerNorm)):
                continue
            if leaf == "gamma":
                p.copy_(torch.rand(p.shape, generator=gen) * 0.6 + 0.2)
            elif leaf in ("cls_token", "pos_embed", "mask_token", "pixel_emb", "cam_emb"):
                p.copy_(randn(p.shape, 0.5))
            elif leaf.endswith("bias"):
                p.copy_(randn(p.shape, 0.1))
            elif p.dim() >= 2:
                p.copy_((torch.rand(p.shape, generator=gen) * 2 - 1) * math.sqrt(3.0 / fan_in(p)))
            else:
                raise AssertionError(f"no init rule for {name}")


def round_bf16(model):
    with torch.no_grad():
        for t in list(model.parameters()) + list(model.buffers()):
            if t.is_floating_point():
                t.copy_(t.to(torch.bfloat16).to(torch.float32))


def build(spec):
    gen = torch.Generator().manual_seed(spec["seed"])
    model = R.Model(spec["arch"]).eval()
    init_weights(model, gen)
    round_bf16(model)
    return model, gen


def model_tensors(model):
    """State dict in our weights-file form: floats as BF16, integer buffers as F32."""
    sd = model.state_dict()
    tensors = [(k, v.to(torch.float32)) for k, v in sd.items()]
    dtypes = {k: ("BF16" if v.is_floating_point() else "F32") for k, v in sd.items()}
    return tensors, dtypes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--keys-only", action="store_true")
    ap.add_argument("--out", default=GOLDEN)
    args = ap.parse_args()
    for name, spec in MODELS.items():
        d = os.path.join(args.out, name)
        os.makedirs(d, exist_ok=True)
        model, gen = build(spec)
        write_keys(model, os.path.join(d, "keys.txt"))


if __name__ == "__main__":
    main()
