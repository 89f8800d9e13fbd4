#!/usr/bin/python3
"""Convert published NeMO files into nemo.cpp's safetensors formats.

  convert_checkpoint.py IN.pth OUT.safetensors [--dtype f32|f16|bf16]
      a PyTorch Lightning checkpoint (dict with `state_dict`, the model's keys prefixed
      `model.`, and `hyper_parameters.config`, an OmegaConf DictConfig or a dict) -> weights
      file (format nemo-model; tensor names without `model.`; config as JSON metadata;
      checkpoint_id, the same for every --dtype of one checkpoint, see checkpoint_id()).
      Like the published loader (strict=False), tensors the model does not use are listed
      and skipped; a tensor it needs and the file lacks is an error.
  convert_checkpoint.py NeMO.pt OUT.nemo [--fingerprint HEX] [--num-templates N] [--image-size S]
      a published NeMO dict (surface_points, features_3d, features_3d_updated, sample_points,
      distances, gradients [, scale_factor]) -> NeMO object file (format nemo-object).

The input is read by safe_pickle, never by torch.load: only the globals that rebuild
tensors and plain data (and OmegaConf's containers, as data) are accepted, Lightning's
classes become inert placeholders, and a file naming anything else (a function, any other
class) is refused before anything in it is run. There is no switch to turn that off.
Runs with Debian's python3-torch (1.13; used for the dtype conversion) and
python3-omegaconf (resolves the config's interpolations). Anything unexpected ends the
program with one line on stderr and exit status 1. The output is written to a temporary
file next to OUT and renamed into place.
"""
import argparse
import collections.abc
import hashlib
import json
import math
import os
import sys

if __package__:  # nemo_cpp's copy (_convert_checkpoint), beside its copies of the two
    from . import _safe_pickle as safe_pickle, _safetensors_io as safetensors_io
else:
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import safe_pickle  # noqa: E402  (reads torch.save files without running what they name)
    import safetensors_io  # noqa: E402  (the project's pure-Python safetensors reader/writer)


class ConvertError(Exception):
    pass


def fail(msg):
    raise ConvertError(msg)


def load_file(path):
    """The object a torch.save file holds (safe_pickle: tensors as safe_pickle.Tensor, nothing
    the file names is run) and the Lightning classes read as inert placeholders."""
    try:
        return safe_pickle.load(path)
    except safe_pickle.Refused as e:
        fail(f"refused, nothing converted: {e.detail}")
    except safe_pickle.ReadError as e:
        fail(f"cannot read it as a PyTorch file: {e.detail}")


def as_torch(v):
    """A torch tensor of a safe_pickle.Tensor (a view of its storage, no copy); other values
    as they are."""
    import numpy as np
    import torch
    if not isinstance(v, safe_pickle.Tensor):
        return v
    a = v.array()
    if v.dtype == "bfloat16":  # numpy has no bfloat16: the bit patterns, viewed
        return torch.from_numpy(a.view(np.int16)).view(torch.bfloat16)
    return torch.from_numpy(a)


def refuse_placeholder(obj, what):
    if isinstance(obj, safe_pickle.Placeholder) and not isinstance(obj, safe_pickle.OmegaConfObject):
        fail(f"{what} is a {obj.global_name}, which the converter reads only as inert data")


NEMO_KEYS = ("surface_points", "features_3d", "features_3d_updated", "sample_points", "distances", "gradients")
TOP_PREFIXES = ("backbone.", "backbone_out.", "point_encoder.", "nemo.", "dense_xyz_mapping.")
# Config fields the engine reads (reference-model.md section 1) and their types.
CONFIG_FIELDS = {
    ("dataset", "img_size"): int,
    ("model", "backbone_name"): str, ("model", "backbone_type"): str,
    ("model", "backbone_out_dim"): int, ("model", "pos_enc_length"): int,
    ("model", "encoder_layers"): int, ("model", "lifting_decoder_layers"): int,
    ("model", "lifting_cross_attention_layers"): int, ("model", "lifting_self_attention_layers"): int,
    ("model", "norm_first"): bool, ("model", "use_flash_attn"): bool,
    ("model", "decoder_layers"): int, ("model", "cross_attention_layers"): int,
    ("model", "self_attention_layers"): int, ("model", "head_type"): str,
    ("model", "dpt_output_channel"): int, ("model", "dpt_depth_mode"): list,
    ("model", "dpt_conf_mode"): list, ("model", "patch_size"): int,
}


def config_json(cfg):
    """JSON text of a config dict; non-finite floats become the strings "inf", "-inf", "nan"."""
    def fix(v):
        if isinstance(v, dict):
            return {str(k): fix(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [fix(x) for x in v]
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        if v is None or isinstance(v, (bool, int, float, str)):
            return v
        fail(f"config value of unsupported type {type(v).__name__}: {v!r}")
    return json.dumps(fix(cfg), sort_keys=True, separators=(",", ":"), allow_nan=False)


def hyper_parameters_config(hp):
    """hyper_parameters.config as plain data. An OmegaConf container (the config, or all of
    hyper_parameters) is rebuilt by omegaconf from the plain data the file holds, and its
    interpolations resolved, as the published code's OmegaConf would."""
    whole = isinstance(hp, safe_pickle.OmegaConfObject)
    if whole:
        hp = safe_pickle.omegaconf_plain(hp)
    if not isinstance(hp, collections.abc.Mapping) or "config" not in hp:
        fail("checkpoint lacks hyper_parameters.config")
    cfg = hp["config"]
    refuse_placeholder(cfg, "hyper_parameters.config")
    if whole or isinstance(cfg, safe_pickle.OmegaConfObject):
        from omegaconf import OmegaConf
        try:
            node = OmegaConf.create(dict(hp))["config"] if whole else OmegaConf.create(safe_pickle.omegaconf_plain(cfg))
            if OmegaConf.is_config(node):
                cfg = OmegaConf.to_container(node, resolve=True)
            else:
                cfg = node
        except Exception as e:  # unresolvable interpolations and the like
            fail(f"cannot resolve hyper_parameters.config: {type(e).__name__}: {e}")
    elif type(cfg).__module__.startswith("omegaconf."):  # a live DictConfig (a checkpoint dict in memory)
        from omegaconf import OmegaConf
        cfg = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(cfg, dict):
        fail(f"hyper_parameters.config is a {type(cfg).__name__}, expected a DictConfig or dict")
    return cfg


def check_config(cfg):
    for (sec, key), typ in CONFIG_FIELDS.items():
        if not isinstance(cfg.get(sec), dict) or key not in cfg[sec]:
            fail(f"config lacks {sec}.{key}")
        v = cfg[sec][key]
        ok = isinstance(v, typ) and not (typ is int and isinstance(v, bool))
        if not ok:
            fail(f"config {sec}.{key} = {v!r} is not of type {typ.__name__}")
    m = cfg["model"]
    if m["backbone_name"] != "dinov2":
        fail(f"config model.backbone_name = {m['backbone_name']!r}, only 'dinov2' exists")
    if m["backbone_type"] not in ("vits14", "vitb14", "vitl14", "vitg14"):
        fail(f"config model.backbone_type = {m['backbone_type']!r} is not a DINOv2 hub variant")
    if m["use_flash_attn"]:
        fail("config model.use_flash_attn = true: the published code cannot build that model")
    if m["head_type"] not in ("dpt", "linear"):
        fail(f"config model.head_type = {m['head_type']!r}, expected dpt or linear")
    if m["pos_enc_length"] < 0 or m["pos_enc_length"] % 6:
        fail(f"config model.pos_enc_length = {m['pos_enc_length']} is not a multiple of 6")
    for k in ("dpt_depth_mode", "dpt_conf_mode"):
        mode = m[k]
        if len(mode) != 3 or not isinstance(mode[0], str):
            fail(f"config model.{k} = {mode!r} is not [name, vmin, vmax]")
        for b in mode[1:]:
            try:
                float(b)
            except (TypeError, ValueError):
                fail(f"config model.{k} bound {b!r} is not a number")


def fmt(shape):
    return "[" + ",".join(str(int(s)) for s in shape) + "]"


def shape_of(sd, name):
    if name not in sd:
        fail(f"checkpoint lacks tensor {name}")
    return tuple(sd[name].shape)


def check_tensors(sd, cfg):
    import torch
    m = cfg["model"]
    for k, v in sd.items():
        if not isinstance(v, torch.Tensor):
            fail(f"state_dict entry {k} is a {type(v).__name__}, not a tensor")
        if v.is_floating_point():
            if v.dtype not in (torch.float32, torch.float16, torch.bfloat16, torch.float64):
                fail(f"tensor {k} has unsupported dtype {v.dtype}")
            if not bool(torch.isfinite(v).all()):
                fail(f"tensor {k} holds non-finite values")
        elif not k.endswith("num_batches_tracked"):
            fail(f"tensor {k} has non-floating dtype {v.dtype}")
    for k, v in sd.items():
        if k.startswith("point_encoder."):
            twin = "nemo." + k
            if twin not in sd or tuple(sd[twin].shape) != tuple(v.shape) or not torch.equal(sd[twin], v):
                fail(f"tensor {twin} missing or different from {k} (the point encoder is shared)")
    P = m["patch_size"]
    pe = shape_of(sd, "backbone.patch_embed.proj.weight")
    if len(pe) != 4 or pe[1:] != (3, P, P):
        fail(f"backbone.patch_embed.proj.weight has shape {fmt(pe)}, expected [D,3,{P},{P}] (patch_size)")
    D = pe[0]
    pos = shape_of(sd, "backbone.pos_embed")
    M = int(round(math.sqrt(max(pos[1] - 1, 0)))) if len(pos) == 3 else -1
    if len(pos) != 3 or pos[0] != 1 or pos[2] != D or M * M + 1 != pos[1]:
        fail(f"backbone.pos_embed has shape {fmt(pos)}, expected [1,1+M*M,{D}]")
    d = m["backbone_out_dim"]
    has_bo = "backbone_out.out_conv.0.weight" in sd
    if has_bo != (D != d):
        fail(f"backbone width {D} vs backbone_out_dim {d}: backbone_out block "
             f"{'present' if has_bo else 'absent'}, expected {'absent' if D == d else 'present'}")
    udf = shape_of(sd, "nemo.nudf.skip_mlp.input_layer.weight")
    if udf[1] != d:
        fail(f"nemo.nudf.skip_mlp.input_layer.weight has shape {fmt(udf)}, expected input width {d}")
    pin = shape_of(sd, "point_encoder.skip_mlp.input_layer.weight")[1]
    if pin != (m["pos_enc_length"] or 3):
        fail(f"point encoder input width {pin} does not match pos_enc_length {m['pos_enc_length']}")
    if m["head_type"] == "dpt":
        C = m["dpt_output_channel"]
        hd = shape_of(sd, "dense_xyz_mapping.regression_head.dpt.head.4.weight")
        if hd[0] != C:
            fail(f"DPT head outputs {hd[0]} channels, config dpt_output_channel = {C}")
        pl = shape_of(sd, "dense_xyz_mapping.regression_head.dpt.patch_linear.weight")
        if pl != (C * P * P, C * 256):
            fail(f"dense_xyz_mapping.regression_head.dpt.patch_linear.weight has shape {fmt(pl)}, "
                 f"expected [{C * P * P},{C * 256}]")
    for prefix, key in (("nemo.cross_view_encoder.transformers_self.", "encoder_layers"),
                        ("nemo.lifting.decoder_layer.", "lifting_decoder_layers"),
                        ("nemo.lifting.cross_attention_layer.", "lifting_cross_attention_layers"),
                        ("nemo.lifting.self_attention_layer.", "lifting_self_attention_layers"),
                        ("dense_xyz_mapping.decoder.", "decoder_layers"),
                        ("dense_xyz_mapping.cross_attention.", "cross_attention_layers"),
                        ("dense_xyz_mapping.self_attention.", "self_attention_layers"),
                        ("backbone.blocks.", None)):
        layers = {}
        for k in sd:
            if k.startswith(prefix):
                index, _, rest = k[len(prefix):].partition(".")
                layers.setdefault(index, set()).add(rest)
        if key is not None and len(layers) != m[key]:
            fail(f"checkpoint has {len(layers)} layers {prefix}*, config {key} = {m[key]}")
        # Every layer of a stack has the same tensors: one missing from a layer is named.
        every = set().union(*layers.values()) if layers else set()
        for index in sorted(layers, key=lambda i: (len(i), i)):
            for rest in sorted(every - layers[index]):
                fail(f"checkpoint lacks tensor {prefix}{index}.{rest} (the other layers have it)")


DTYPES = {"f32": "F32", "f16": "F16", "bf16": "BF16"}


def model_tensors(state_dict):
    """The model's tensors (names without `model.`) and the names of the entries it does not
    use: keys without the `model.` prefix or outside the model's top-level modules."""
    refuse_placeholder(state_dict, "checkpoint state_dict")
    if not isinstance(state_dict, collections.abc.Mapping) or not state_dict:
        fail("checkpoint state_dict is empty or not a dict")
    sd, unused = {}, []
    for k, v in state_dict.items():
        name = k[len("model."):] if isinstance(k, str) and k.startswith("model.") else None
        if name is not None and name.startswith(TOP_PREFIXES):
            sd[name] = as_torch(v)
        else:
            unused.append(str(k))
    if not sd:
        fail(f"state_dict lacks the 'model.' prefix on all {len(state_dict)} keys, or none is part of the NeMO model")
    return sd, unused


CHECKPOINT_ID_DIGITS = 32  # hex digits (128 bits) of the SHA-256 kept


def checkpoint_id(tensors, config_text):
    """The checkpoint's identity, metadata `checkpoint_id`: the first 32 hex digits of a
    SHA-256 over a version tag, the config JSON and, in name order, each tensor's name,
    shape and float32 little-endian values -- taken BEFORE the cast to the output dtype.
    The file's own fingerprint (nemo-fp1 over its bytes) differs between the F32, F16 and
    BF16 files of one checkpoint, and the engine would refuse a NeMO encoded with one of
    them when decoding with another; this digest is the same for all of them, and the
    engine takes it as the model's identity instead of hashing the whole file at load.
    `tensors`: (name, float32 tensor) pairs."""
    import numpy as np
    h = hashlib.sha256(b"nemo-checkpoint-id-1\0")
    h.update(config_text.encode("utf-8") + b"\0")
    for name, v in sorted(tensors, key=lambda kv: kv[0]):
        a = np.ascontiguousarray(v.detach().cpu().contiguous().numpy(), dtype="<f4")
        h.update(name.encode("utf-8") + b"\0")
        h.update(json.dumps([int(d) for d in a.shape]).encode("ascii") + b"\0")
        h.update(a.reshape(-1))  # the buffer itself, no copy
    return h.hexdigest()[:CHECKPOINT_ID_DIGITS]


def convert_checkpoint(ckpt, out, dtype):
    """Writes the weights file; returns the number of tensors written and the unused names."""
    import torch
    cfg = hyper_parameters_config(ckpt.get("hyper_parameters"))
    sd, unused = model_tensors(ckpt["state_dict"])
    check_config(cfg)
    check_tensors(sd, cfg)
    target = DTYPES[dtype]
    tensors, dts = [], {}
    for k, v in sd.items():
        v = v.detach().cpu()
        if v.is_floating_point():
            if target == "F16" and float(v.abs().max()) > 65504.0:
                fail(f"tensor {k} has values beyond the f16 range; use --dtype f32 or bf16")
            dts[k] = target
        else:
            dts[k] = "F32"  # num_batches_tracked: a count, unused at inference
        tensors.append((k, v.to(torch.float32)))
    text = config_json(cfg)
    safetensors_io.save(out, tensors, dtypes=dts,
                        metadata={"format": "nemo-model", "config": text,
                                  "checkpoint_id": checkpoint_id(tensors, text)})
    return len(tensors), unused


def convert_nemo(obj, out, fingerprint, num_templates, image_size):
    import torch
    obj = {k: as_torch(v) for k, v in obj.items()}
    extra = set(obj) - set(NEMO_KEYS) - {"scale_factor"}
    if extra:
        fail(f"NeMO dict has unexpected entries {sorted(extra)}")
    for k in NEMO_KEYS:
        if k not in obj:
            fail(f"NeMO dict lacks {k}")
        if not isinstance(obj[k], torch.Tensor) or not obj[k].is_floating_point():
            fail(f"NeMO entry {k} is not a floating-point tensor")
    ts = {}
    for k in NEMO_KEYS:
        v = obj[k].detach().cpu().to(torch.float32)
        if v.dim() == 3:
            if v.shape[0] != 1:
                fail(f"NeMO entry {k} holds a batch of {v.shape[0]} NeMOs; convert one at a time")
            v = v[0]
        if v.dim() != 2:
            fail(f"NeMO entry {k} has shape {fmt(obj[k].shape)}, expected [1,n,c] or [n,c]")
        if not bool(torch.isfinite(v).all()):
            fail(f"NeMO entry {k} holds non-finite values")
        ts[k] = v
    n = ts["sample_points"].shape[0]
    d = ts["features_3d"].shape[1]
    want = {"surface_points": 3, "features_3d": d, "features_3d_updated": d, "sample_points": 3,
            "distances": 1, "gradients": 3}
    for k, c in want.items():
        if tuple(ts[k].shape) != (n, c):
            fail(f"NeMO entry {k} has shape {fmt(ts[k].shape)}, expected [{n},{c}]")
    # Checked after the arrays, so that a broken file is named as such first.
    if num_templates is None or num_templates < 1:
        fail("a NeMO.pt does not record how many templates encoded it: give --num-templates N "
             "(N >= 1), the count of template images the NeMO was encoded from")
    meta = {"format": "nemo-object", "version": "1", "model_fingerprint": fingerprint,
            "num_templates": str(num_templates), "image_size": str(image_size)}
    sf = obj.get("scale_factor")
    if sf is not None:
        try:
            meta["scale_factor"] = repr(float(sf))
        except (TypeError, ValueError):
            fail(f"NeMO scale_factor {sf!r} is not a number")
    safetensors_io.save(out, [(k, ts[k]) for k in NEMO_KEYS], metadata=meta)
    return n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--dtype", choices=sorted(DTYPES), default="f32", help="weights: dtype of floating tensors")
    ap.add_argument("--fingerprint", default="unknown", help="NeMO: fingerprint of the model that encoded it")
    ap.add_argument("--num-templates", type=int, default=None,
                    help="NeMO: templates it was encoded from (required: a NeMO.pt does not record it)")
    ap.add_argument("--image-size", type=int, default=224, help="NeMO: image side S used to encode it")
    args = ap.parse_args(argv)
    try:
        obj, placeholders = load_file(args.input)
        if not isinstance(obj, dict):
            fail(f"{args.input} holds a {type(obj).__name__}, expected a checkpoint or NeMO dict")
        if "state_dict" in obj:
            n, unused = convert_checkpoint(obj, args.output, args.dtype)
            if unused:
                shown = ", ".join(unused[:8]) + (f", ... ({len(unused) - 8} more)" if len(unused) > 8 else "")
                print(f"skipped {len(unused)} state_dict entries the model does not use: {shown}")
            if placeholders:
                print(f"parts of {args.input} the model does not use, read as inert data: "
                      f"{', '.join(placeholders)}")
            print(f"wrote {args.output}: {n} tensors ({args.dtype})")
        elif any(k in obj for k in NEMO_KEYS):
            n = convert_nemo(obj, args.output, args.fingerprint, args.num_templates, args.image_size)
            print(f"wrote {args.output}: NeMO with {n} points")
        else:
            fail(f"{args.input} is neither a Lightning checkpoint (no state_dict) nor a NeMO dict")
    except ConvertError as e:
        print(f"convert_checkpoint: {args.input}: {' '.join(str(e).split())}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"convert_checkpoint: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # a structure none of the checks foresaw: still one line
        msg = " ".join(str(e).split())
        print(f"convert_checkpoint: {args.input}: unexpected content ({type(e).__name__}: {msg})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
