#!/usr/bin/python3
"""Writes the bundled default model, weights/default/model.safetensors (scripts/demo, and
any `nemo` command whose --weights is omitted).

  scripts/make_default_model.py [OUT]        (default weights/default/model.safetensors)

Deterministic random weights from the PyTorch reference (tests/reference/nemo_ref.py),
initialised and calibrated as the golden models are (tests/reference/make_golden.py:
activations O(1), the UDF output and every DPT output channel standardized on fixed random
inputs, so distances, masks and confidences are not saturated), stored in BF16.
No trained model: its maps are noise, but every stage of the engine runs at the demo's
sizes. Published where it matters to the tools: image size 224, patch 14 (so 224 px images
and real-size crops work), all 8 DPT output channels, the published code's modes depth
tanh,-1,1 and conf tanh,1,2 (its demo's pose threshold 1.2 applies). Small elsewhere:
ViT width 64 x 2 blocks, d = 64, point encoder 8 x 32, UDF 16 x 64, DPT features 32.
Size ~8.5 MB, three quarters of it patch_linear ([C*P*P, C*16*16] = [1568, 2048], fixed
by C = 8 and P = 14). Same bytes on every run (one torch thread).
"""
import os
import sys

import torch

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.join(ROOT, "tests", "reference"))
sys.path.insert(0, os.path.join(ROOT, "weights"))
import make_golden as G  # noqa: E402
import nemo_ref as R  # noqa: E402
import safetensors_io as st  # noqa: E402
from convert_checkpoint import config_json  # noqa: E402

SPEC = dict(
    arch=R.Arch(img_size=224, patch=14, vit_dim=64, vit_depth=2, pos_grid=37, d=64,
                pos_enc_length=36, point_hidden=32, udf_hidden=64,
                encoder_layers=1, lifting_decoder_layers=1, lifting_cross_attention_layers=1,
                lifting_self_attention_layers=1, decoder_layers=2, cross_attention_layers=1,
                self_attention_layers=1, norm_first=False, dpt_features=32, dpt_last_dim=16,
                out_channels=8, depth_mode=("tanh", -1.0, 1.0), conf_mode=("tanh", 1.0, 2.0),
                backbone_type="vits14"),  # nominal: the engine reads widths from the shapes
    seed=4, templates=4, template_hw=(224, 224), queries=2, query_hw=(240, 320), points=1500)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "weights", "default", "model.safetensors")
    torch.set_num_threads(1)  # summation order independent of the machine
    model, _ = G.build(SPEC)
    tensors, dtypes = G.model_tensors(model)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    st.save(out, tensors, dtypes=dtypes,
            metadata={"format": "nemo-model", "config": config_json(SPEC["arch"].config())})
    print(f"wrote {out} ({os.path.getsize(out) / 1e6:.1f} MB, "
          f"{sum(t.numel() for _, t in tensors) / 1e6:.2f} M values)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
