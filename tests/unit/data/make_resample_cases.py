#!/usr/bin/python3
"""Writes resample_cases.json: small inputs and torch 1.13 outputs for test_resample.cpp.

Run with Debian's python3-torch:  /usr/bin/python3 tests/unit/data/make_resample_cases.py
Every tensor is stored channels last ([h, w, c] flattened), as the kernels use it.
Antialiased bicubic is torch's interpolate(antialias=True), which is what torchvision
Resize(BICUBIC, antialias=True) calls on a float tensor.
"""
import json
import os

import torch
import torch.nn.functional as F


def hwc(t):  # [1, c, h, w] -> flat [h, w, c] list of exact float32 values
    return [float(v) for v in t[0].permute(1, 2, 0).contiguous().reshape(-1).tolist()]


def randn(*shape):  # values on a 1/64 grid keep the stored inputs short and exact
    return (torch.randn(*shape) * 64).round() / 64


def case(kind, x, y, **extra):
    return dict(kind=kind, h=x.shape[2], w=x.shape[3], c=x.shape[1], out_h=y.shape[2],
                out_w=y.shape[3], x=hwc(x), y=hwc(y), **extra)


def main():
    torch.manual_seed(3)
    cases = []
    # DINOv2 position grid 37 x 37 -> g x g, called with scale factor (g + 0.1) / 37.
    for g in (2, 4, 16):
        x = randn(1, 1, 37, 37)
        s = (g + 0.1) / 37
        y = F.interpolate(x, scale_factor=(s, s), mode="bicubic", align_corners=False)
        cases.append(case("bicubic_scale", x, y, scale_h=s, scale_w=s))
    for (h, w, sh, sw) in ((5, 7, 2.5, 1.7), (9, 6, 0.6, 1.0)):
        x = randn(1, 2, h, w)
        y = F.interpolate(x, scale_factor=(sh, sw), mode="bicubic", align_corners=False)
        cases.append(case("bicubic_scale", x, y, scale_h=sh, scale_w=sw))
    for (h, w, c) in ((5, 7, 3), (1, 4, 2), (6, 6, 5)):
        x = randn(1, c, h, w)
        y = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        cases.append(case("bilinear2x", x, y))
    for (h, w, oh, ow) in ((45, 37, 28, 23), (60, 50, 28, 24), (9, 11, 20, 17), (30, 20, 30, 13),
                           (17, 17, 17, 17)):
        x = (torch.rand(1, 1, h, w) * 256).floor() / 256
        y = F.interpolate(x, size=(oh, ow), mode="bicubic", align_corners=False, antialias=True)
        cases.append(case("bicubic_antialias", x, y))
    for (h, w, oh, ow) in ((7, 5, 16, 11), (13, 9, 5, 4), (4, 4, 8, 8), (6, 10, 9, 3)):
        x = randn(1, 2, h, w)
        y = F.interpolate(x, size=(oh, ow), mode="nearest")
        cases.append(case("nearest", x, y))
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "resample_cases.json")
    with open(out, "w") as f:
        json.dump(dict(torch_version=torch.__version__, cases=cases), f, separators=(",", ":"))


if __name__ == "__main__":
    main()
