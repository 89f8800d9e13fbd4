#!/usr/bin/python3
"""Writes the fuzz seed corpora (tiny, committed): corpus/safetensors,
corpus/nemo_object, corpus/config, corpus/image. The safetensors seeds come from the Python
reference writer (an independent
implementation), so tests/unit/test_safetensors.cpp also reads small.safetensors to check
interoperability. Run: /usr/bin/python3 tests/fuzz/make_seeds.py"""
import io
import json
import os
import sys

import torch
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "weights"))
import safetensors_io  # noqa: E402

CONFIG = {
    "dataset": {"img_size": 224},
    "model": {
        "backbone_name": "dinov2", "backbone_type": "vitb14", "backbone_out_dim": 768,
        "pos_enc_length": 36, "encoder_layers": 2, "lifting_decoder_layers": 1,
        "lifting_cross_attention_layers": 1, "lifting_self_attention_layers": 1,
        "norm_first": False, "use_flash_attn": False, "decoder_layers": 2,
        "cross_attention_layers": 1, "self_attention_layers": 1, "head_type": "dpt",
        "dpt_output_channel": 8, "dpt_depth_mode": ["tanh", "-inf", "inf"],
        "dpt_conf_mode": ["exp", 1, "inf"], "patch_size": 14,
    },
}


def out(*parts):
    p = os.path.join(HERE, "corpus", *parts)
    os.makedirs(os.path.dirname(p), exist_ok=True)
    return p


def main():
    # x = (i - 5.5) / 3 for i < 12, in the dtypes the reader supports.
    x = (torch.arange(12, dtype=torch.float32) - 5.5) / 3
    safetensors_io.save(out("safetensors", "small.safetensors"),
                        [("f32", x.reshape(3, 4)), ("f16", x.reshape(2, 6)),
                         ("bf16", x.reshape(12)), ("scalar", torch.tensor(2.5))],
                        metadata={"format": "nemo-model", "config": json.dumps(CONFIG)},
                        dtypes={"f32": "F32", "f16": "F16", "bf16": "BF16", "scalar": "F32"})
    safetensors_io.save(out("safetensors", "empty.safetensors"), [])

    # A NeMO object of 3 points, width 4 (interfaces.md: tensors and metadata).
    g = torch.Generator().manual_seed(0)
    n, d = 3, 4
    grad = torch.randn(n, 3, generator=g)
    nemo = [("surface_points", torch.rand(n, 3, generator=g) * 2 - 1),
            ("features_3d", torch.randn(n, d, generator=g)),
            ("features_3d_updated", torch.randn(n, d, generator=g)),
            ("sample_points", torch.rand(n, 3, generator=g) * 2 - 1),
            ("distances", torch.rand(n, 1, generator=g)),
            ("gradients", grad / grad.norm(dim=1, keepdim=True))]
    safetensors_io.save(out("nemo_object", "small.nemo"), nemo,
                        metadata={"format": "nemo-object", "version": "1",
                                  "model_fingerprint": "0123456789abcdef", "num_templates": "2",
                                  "image_size": "224"})

    with open(out("config", "config.json"), "w") as f:
        json.dump(CONFIG, f)
    with open(out("config", "bad_type.json"), "w") as f:
        bad = json.loads(json.dumps(CONFIG))
        bad["model"]["encoder_layers"] = "2"
        json.dump(bad, f)

    rgb = Image.new("RGB", (8, 6))
    rgb.putdata([(x * 30, y * 40, (x + y) * 15) for y in range(6) for x in range(8)])
    for name, img, fmt, kw in [
        ("rgb.png", rgb, "PNG", {}),
        ("grey.png", rgb.convert("L"), "PNG", {}),
        ("rgba.png", rgb.convert("RGBA"), "PNG", {}),
        ("palette.png", rgb.convert("P"), "PNG", {}),
        ("rgb.jpg", rgb, "JPEG", {"quality": 90}),
        ("progressive.jpg", rgb, "JPEG", {"quality": 90, "progressive": True}),
        ("rgb.bmp", rgb, "BMP", {}),
    ]:
        buf = io.BytesIO()
        img.save(buf, fmt, **kw)
        with open(out("image", name), "wb") as f:
            f.write(buf.getvalue())


if __name__ == "__main__":
    main()
