#!/usr/bin/python3
"""Renders the demo's images: template views and a scene of a textured box.

A box with a different procedural texture on each face, seen by a pinhole camera, drawn
with the training data's ray caster (tests/reference/train/render.py). Writes templates/*.png (object-centred square crops on a
plain background), scene.png (the object among distractors on a textured
background) and scene.json (intrinsics, ground-truth object-to-camera pose, box).
Deterministic: the same files every run.

usage: make_demo_images.py OUT_DIR   (the committed set: weights/default/demo)
"""
import json
import math
import os
import sys

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "reference", "train"))
import render  # noqa: E402  (the training data's ray caster; one renderer for both)

HALF = np.array([0.05, 0.035, 0.025])  # box half extents in metres


def box_texture(p):
    """RGB in [0,1] for points p [n,3] on the box: each face its own colour and pattern
    (stripes, checkers, dots), so that views are easy to tell apart."""
    base = np.array([[0.85, 0.25, 0.2], [0.2, 0.6, 0.85], [0.9, 0.8, 0.2],
                     [0.3, 0.75, 0.35], [0.75, 0.35, 0.8], [0.95, 0.55, 0.15]])
    axis = np.argmax(np.abs(p) / HALF[None], axis=1)
    face = axis * 2 + (np.take_along_axis(p, axis[:, None], 1)[:, 0] > 0)
    other = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    u = (np.take_along_axis(p, other[:, :1], 1)[:, 0] / HALF[other[:, 0]] + 1) / 2
    v = (np.take_along_axis(p, other[:, 1:], 1)[:, 0] / HALF[other[:, 1]] + 1) / 2
    stripes = (np.floor(u * 6) + np.floor(v * 4)) % 2
    waves = (np.sin(u * 25 + v * 9) > 0).astype(float)
    dots = (((u * 5) % 1 - 0.5) ** 2 + ((v * 5) % 1 - 0.5) ** 2 < 0.08).astype(float)
    pattern = np.choose(face % 3, [stripes, waves, dots])
    return base[face] * (0.55 + 0.45 * pattern[:, None])


BOX = render.box_mesh(HALF, box_texture)
LIGHT = np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8])


def draw(K, R, t, width, height, background):
    """The box (object-to-camera R, t) over `background`; returns the image and its mask."""
    rgb, _, amodal, _ = render.render(K, height, width, background, [(BOX, R, t)], LIGHT)
    return rgb, amodal


def rotation(rx, ry, rz):
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def pose_looking_at(distance, azimuth, elevation, roll=0.0):
    """Object-to-camera pose of a camera on a sphere looking at the object's origin."""
    R = rotation(elevation, azimuth, roll)
    return R, np.array([0.0, 0.0, distance])


def save(path, img):
    cv2.imwrite(path, cv2.cvtColor((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR))


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = sys.argv[1]
    os.makedirs(os.path.join(out, "templates"), exist_ok=True)
    rng = np.random.default_rng(7)
    side = 224
    Kt = np.array([[300.0, 0, side / 2], [0, 300.0, side / 2], [0, 0, 1]])
    views = [(0.0, 0.5), (1.2, 0.3), (2.4, 0.7), (3.6, 0.2), (4.8, -0.4)]
    for i, (az, el) in enumerate(views):
        R, t = pose_looking_at(0.3, az, el)
        img, _ = draw(Kt, R, t, side, side, np.full((side, side, 3), 0.08))
        save(os.path.join(out, "templates", f"template_{i}.png"), img)

    W, H = 640, 480
    K = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
    noise = rng.random((H // 60 + 2, W // 60 + 2, 3))
    bg = cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 0.5 + 0.2
    for _ in range(4):  # flat distractor patches
        x, y = rng.integers(0, W - 80), rng.integers(0, H - 80)
        bg[y:y + 60, x:x + 70] = rng.random(3)
    R = rotation(0.4, 0.9, 0.2)
    t = np.array([0.03, -0.02, 0.45])
    scene, hit = draw(K, R, t, W, H, bg)
    save(os.path.join(out, "scene.png"), scene)
    ys, xs = np.nonzero(hit)
    x0, y0, x1, y1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
    cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) * 0.6
    box = [round(cx - half), round(cy - half), round(cx - half) + round(2 * half), round(cy - half) + round(2 * half)]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    meta = {"intrinsics": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], "box": box,
            "object_bbox": [int(x0), int(y0), int(x1), int(y1)], "T_object_to_camera": T.tolist()}
    with open(os.path.join(out, "scene.json"), "w") as f:
        json.dump(meta, f, indent=1)


if __name__ == "__main__":
    main()
