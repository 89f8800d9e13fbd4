#!/usr/bin/python3
"""Golden tensors for the C++ tests, from deterministic small models of our reference.

  make_golden.py                 write tests/golden/<model>/{keys.txt,model,inputs,encoder,decoder}
  make_golden.py --check         regenerate and compare with the committed files, within bounds
                                 that any correct float32 BLAS and thread count meet (CHECK_BOUNDS)
  make_golden.py --full DIR      a vitb14-size model with random weights + inputs/outputs in DIR
                                 (not committed; for scripts/validate-full and benchmarks)
  make_golden.py --full-f32 FILE the same model with ordinary float32 weights (not rounded to
                                 bf16), as F32 with the converter's checkpoint_id: what a real
                                 checkpoint converted with the defaults is (model file only; for
                                 the benchmarks' f32 and footprint figures)

Layout and tensor names: tests/golden/README.md. Weights are rounded to bf16 first and the
reference computes in float32 with those values, so the BF16 model files are exact.
"""
import argparse
import json
import math
import os
import sys
import tempfile

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import nemo_ref as R  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "weights"))
import safetensors_io as st  # noqa: E402
from convert_checkpoint import checkpoint_id, config_json  # noqa: E402  (the converter's own)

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
        arch=R.Arch(img_size=28, patch=7, vit_dim=128, vit_depth=2, pos_grid=3, d=32,
                    backbone_out_hidden=48, pos_enc_length=0, point_hidden=32, udf_hidden=64,
                    encoder_layers=1, lifting_decoder_layers=2, lifting_cross_attention_layers=0,
                    lifting_self_attention_layers=1, decoder_layers=1, cross_attention_layers=2,
                    self_attention_layers=2, norm_first=True, dpt_features=32, dpt_last_dim=16,
                    depth_mode=("square", -INF, INF), conf_mode=("exp", 1.0, INF),
                    num_cam_emb=32, backbone_type="vits14"),
        seed=2, templates=2, template_hw=(100, 130), queries=2, query_hw=(40, 28), points=96),
}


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


def make_inputs(spec, gen):
    S = spec["arch"].img_size
    timg = torch.rand((spec["templates"],) + tuple(spec["template_hw"]) + (3,), generator=gen)
    qimg = torch.rand((spec["queries"],) + tuple(spec["query_hw"]) + (3,), generator=gen)
    pts = torch.rand((spec["points"], 3), generator=gen) * 2 - 1
    return {"template_images": timg, "templates": R.preprocess(timg, S).permute(0, 2, 3, 1),
            "sample_points": pts, "query_images": qimg,
            "queries": R.preprocess(qimg, S).permute(0, 2, 3, 1)}


def standardize(linear, rows, x, mean=0.0, std=1.0):
    """Rescale rows of `linear` so that its output x[..., rows] (computed with the current
    weights) gets the given mean and std: keeps the UDF and DPT outputs off their rails."""
    with torch.no_grad():
        xm, xs = x.mean(), x.std()
        k = std / float(xs)
        linear.weight[rows] *= k
        linear.bias[rows] = (linear.bias[rows] - xm) * k + mean


def calibrate(model, inp):
    enc = model.encode(inp["template_images"], inp["sample_points"])
    udf_out = model.nemo.nudf.skip_mlp.output_layer
    pre = torch.atanh((enc["distances"] / 2 - 1).clamp(-1 + 1e-6, 1 - 1e-6))
    standardize(udf_out, slice(None), pre, 0.0, 0.7)
    dec = model.decode(inp["query_images"], enc["features_3d_updated"])
    pl = model.dense_xyz_mapping.regression_head.dpt.patch_linear
    C, PP = model.arch.out_channels, model.arch.patch ** 2
    for c in range(C):
        standardize(pl, slice(c * PP, (c + 1) * PP), dec["dpt.raw"][..., c], 0.0, 1.0)


def build(spec, bf16=True):
    """Deterministic model + inputs of one spec; weights bf16-exact unless not `bf16`."""
    gen = torch.Generator().manual_seed(spec["seed"])
    model = R.Model(spec["arch"]).eval()
    init_weights(model, gen)
    inp = make_inputs(spec, gen)
    if bf16:
        round_bf16(model)
    calibrate(model, inp)
    if bf16:
        round_bf16(model)
    return model, inp


def write_f32_model(spec, path):
    """The model of `spec` with ordinary float32 weights, written as the converter writes a
    checkpoint with its defaults: F32 tensors, metadata format, config and checkpoint_id."""
    model, _ = build(spec, bf16=False)
    tensors = [(k, v.to(torch.float32).contiguous()) for k, v in model.state_dict().items()]
    config = config_json(spec["arch"].config())
    st.save(path, tensors, metadata={"format": "nemo-model", "config": config,
                                     "checkpoint_id": checkpoint_id(tensors, config)})


def model_tensors(model):
    """State dict in our weights-file form: floats as BF16, integer buffers as F32."""
    sd = model.state_dict()
    tensors = [(k, v.to(torch.float32)) for k, v in sd.items()]
    dtypes = {k: ("BF16" if v.is_floating_point() else "F32") for k, v in sd.items()}
    return tensors, dtypes


ENCODER_SKIP = ("preprocessed", "sample_points")
DECODER_SKIP = ("preprocessed", "backbone.pos_embed")


def generate(spec, outdir, name):
    os.makedirs(outdir, exist_ok=True)
    model, inp = build(spec)
    write_keys(model, os.path.join(outdir, "keys.txt"))
    tensors, dtypes = model_tensors(model)
    st.save(os.path.join(outdir, "model.safetensors"), tensors, dtypes=dtypes,
            metadata={"format": "nemo-model", "config": config_json(spec["arch"].config())})
    meta = {"format": "nemo-golden", "model": name}
    st.save(os.path.join(outdir, "inputs.safetensors"), inp, metadata=meta)
    enc = model.encode(inp["template_images"], inp["sample_points"])
    st.save(os.path.join(outdir, "encoder.safetensors"),
            [(k, v) for k, v in enc.items() if k not in ENCODER_SKIP], metadata=meta)
    dec = model.decode(inp["query_images"], enc["features_3d_updated"])
    st.save(os.path.join(outdir, "decoder.safetensors"),
            [(k, v) for k, v in dec.items() if k not in DECODER_SKIP], metadata=meta)
    return model, inp, enc, dec


FILES = ("keys.txt", "model.safetensors", "inputs.safetensors", "encoder.safetensors", "decoder.safetensors")

# --check bounds on rel_error of every computed tensor (encoder/decoder files), recomputed
# from the committed weights and inputs. Spread measured (2026-12-17, Zen 5) against files
# written under netlib BLAS with 1 thread, for netlib, OpenBLAS 0.3.21 pthread and openmp,
# each with 1 and 2 threads: at most 4.0e-6 for every tensor but the two below (typical
# 1e-6); gradients 7.0e-6; features_3d_updated 3.2e-5. That one is ill-conditioned: it is
# the positional encoding of the surface points, whose sin/cos of frequencies up to
# 2^(L-1)*pi multiply the points' rounding error. Margins: 4x and 9x over the worst.
CHECK_BOUND = 3e-5
CHECK_BOUND_ILL_CONDITIONED = {"features_3d_updated": 3e-4}
# Tensors whose values calibrate() computes from activations before rounding to bf16: a
# value within float32 rounding of a bf16 tie may round either way on another BLAS, so
# they may differ by one bf16 step (measured: none did in the six runs above).
CALIBRATED = ("nemo.nudf.skip_mlp.output_layer.", "dense_xyz_mapping.regression_head.dpt.patch_linear.")


def rel_error(got, want):
    """max |got - want| / max |want|: a normwise error, not thrown by near-zero entries."""
    scale = want.abs().max().item()
    return (got - want).abs().max().item() / (scale if scale > 0 else 1.0)


def model_from_file(path):
    """The reference model rebuilt from a weights file alone (widths from shapes)."""
    tensors, meta, _ = st.load(path)
    arch = R.Arch.from_weights(json.loads(meta["config"]), {k: v.shape for k, v in tensors.items()})
    model = R.Model(arch).eval()
    model.load_state_dict(tensors)
    return model


def compare_weights(fresh, committed):
    """Problems between two weights files: anything but one-bf16-step calibration flips."""
    a, ma, da = st.load(fresh)
    b, mb, db = st.load(committed)
    if (ma, da, list(a)) != (mb, db, list(b)):
        return ["metadata, dtypes or tensor names differ"]
    bad = []
    for k in a:
        if a[k].shape != b[k].shape:
            bad.append(f"{k}: shape {tuple(a[k].shape)} vs {tuple(b[k].shape)}")
            continue
        steps = (a[k].view(torch.int32) - b[k].view(torch.int32)).abs() >> 16  # bf16 steps
        allowed = 1 if k.startswith(CALIBRATED) else 0
        if steps.max().item() > allowed:
            bad.append(f"{k}: {int((steps > 0).sum())} values differ, up to {steps.max().item()} bf16 steps")
    return bad


def compare_outputs(name, report):
    """Problems between the committed encoder/decoder tensors and a recomputation of them
    from the committed weights and inputs (the decoder from the committed NeMO features, so
    each stage's own error is seen)."""
    d = os.path.join(GOLDEN, name)
    model = model_from_file(os.path.join(d, "model.safetensors"))
    inp, _, _ = st.load(os.path.join(d, "inputs.safetensors"))
    enc, _, _ = st.load(os.path.join(d, "encoder.safetensors"))
    dec, _, _ = st.load(os.path.join(d, "decoder.safetensors"))
    got_enc = model.encode(inp["template_images"], inp["sample_points"])
    got_dec = model.decode(inp["query_images"], enc["features_3d_updated"])
    bad = []
    for file, want, got in (("encoder", enc, got_enc), ("decoder", dec, got_dec)):
        for k, v in want.items():
            e = rel_error(got[k], v)
            bound = CHECK_BOUND_ILL_CONDITIONED.get(k, CHECK_BOUND)
            if report:
                print(f"{name}/{file}/{k}: {e:.2e} (bound {bound:.0e})")
            if not e <= bound:
                bad.append(f"{name}/{file}/{k}: rel_error {e:.2e} > {bound:.0e}")
    return bad


def check(report=False):
    """The committed files against a fresh run: keys and inputs exactly (no BLAS is involved
    in them), weights up to calibration flips, computed tensors within CHECK_BOUND."""
    bad = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, spec in MODELS.items():
            generate(spec, os.path.join(tmp, name), name)
            new, old = (lambda f: os.path.join(tmp, name, f)), (lambda f: os.path.join(GOLDEN, name, f))
            if not all(os.path.exists(old(f)) for f in FILES):
                bad.append(f"{name}: committed files missing")
                continue
            with open(new("keys.txt")) as a, open(old("keys.txt")) as b:
                if a.read() != b.read():
                    bad.append(f"{name}/keys.txt differs")
            x, mx, _ = st.load(new("inputs.safetensors"))
            y, my, _ = st.load(old("inputs.safetensors"))
            if mx != my or list(x) != list(y) or not all(torch.equal(x[k], y[k]) for k in x):
                bad.append(f"{name}/inputs.safetensors differs")
            bad += [f"{name}/model.safetensors: {p}" for p in compare_weights(new("model.safetensors"),
                                                                            old("model.safetensors"))]
            bad += compare_outputs(name, report)
    if bad:
        print("golden files do not reproduce:\n  " + "\n  ".join(bad), file=sys.stderr)
        return 1
    print("golden files reproduce (keys and inputs exactly, weights and outputs within bounds)")
    return 0


# The published widths (vitb14, d = 768, 224 px, 1500 points). The published layer counts
# are not in DLR-RM/NeMO's repository (its checkpoint holds the config); these are our choice.
FULL = dict(
    arch=R.Arch(img_size=224, patch=14, vit_dim=768, vit_depth=12, pos_grid=37, d=768,
                pos_enc_length=36, encoder_layers=1, lifting_decoder_layers=2,
                lifting_cross_attention_layers=1, lifting_self_attention_layers=1,
                decoder_layers=2, cross_attention_layers=1, self_attention_layers=1,
                norm_first=False, backbone_type="vitb14"),
    seed=3, templates=4, template_hw=(300, 400), queries=2, query_hw=(240, 320), points=1500)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="compare a fresh run with the committed files")
    ap.add_argument("--report", action="store_true", help="with --check: print every tensor's error")
    ap.add_argument("--full", metavar="DIR", help="write the vitb14-size model and its tensors to DIR")
    ap.add_argument("--full-f32", metavar="FILE",
                    help="write the vitb14-size model with ordinary float32 weights to FILE")
    args = ap.parse_args()
    if args.check:  # on the host's own thread count: the bounds hold for any
        return check(args.report)
    if args.full_f32:
        write_f32_model(FULL, args.full_f32)
        print(f"wrote {args.full_f32}")
        return 0
    if args.full:
        generate(FULL, args.full, "full_vitb14")
        print(f"wrote {args.full}")
        return 0
    torch.set_num_threads(1)  # summation order independent of the machine's core count
    for name, spec in MODELS.items():
        generate(spec, os.path.join(GOLDEN, name), name)
    print(f"wrote {', '.join(MODELS)} under {os.path.normpath(GOLDEN)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
