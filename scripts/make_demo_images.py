#!/usr/bin/python3
"""Renders the demo's images: template views and a scene of one held-out object.

The object is drawn like the held-out split of the training data
(tests/reference/train/dataset.py: a random shape with a held-out texture family, so the
bundled trained model has never seen its shape or texture), from its own seed stream, so
it is not one of the evaluation objects either. Writes
  templates/template_{0..4}.png  object-centred crops at the model's image side (view 0 is
                                 the anchor), made like the training templates
  templates.json                 per template: intrinsics fx,fy,cx,cy and the ground-truth
                                 object-to-camera pose (4x4)
  scene.png                      a full scene (the object once, distractors, maybe an
                                 occluder), as dataset.py --scenes draws them
  scene.json                     intrinsics, a square box around the object for `nemo pose
                                 --box`, the object's amodal box, ground-truth pose
  truth/template_{i}_amodal.png, truth/scene_amodal.png
                                 ground-truth amodal masks (0/255), for tests/e2e
Deterministic: the same files every run.

usage: make_demo_images.py OUT_DIR   (the committed set: weights/default/demo)
"""
import json
import os
import sys

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "reference", "train"))
import dataset  # noqa: E402  (the training data's views and scenes; one renderer for all)
import render  # noqa: E402

SEED = [7, 3]      # the demo object's stream: neither the training ([seed, 0]) nor the held-out ([seed, 1]) one
CROP = 64          # the bundled model's image side
SCENE = 160
TEMPLATES = 5


def save(path, img):
    cv2.imwrite(path, cv2.cvtColor(dataset.to_u8(img), cv2.COLOR_RGB2BGR))


def save_mask(path, mask):
    cv2.imwrite(path, mask.astype(np.uint8) * 255)


def pose(R, t):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T.tolist()


def intrinsics(K):
    return [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out = sys.argv[1]
    os.makedirs(os.path.join(out, "templates"), exist_ok=True)
    os.makedirs(os.path.join(out, "truth"), exist_ok=True)
    rng = np.random.default_rng(np.random.SeedSequence(SEED))
    obj = render.random_object(rng, render.HELDOUT_TEXTURES)
    views = []
    while len(views) < TEMPLATES:  # as dataset.make_split: >= 40 % of the object visible
        v = dataset.view(rng, obj, CROP)
        if v["amodal"].sum() > 0 and v["modal"].sum() >= 0.4 * v["amodal"].sum():
            views.append(v)
    for i, v in enumerate(views):
        save(os.path.join(out, "templates", f"template_{i}.png"), v["rgb"])
        save_mask(os.path.join(out, "truth", f"template_{i}_amodal.png"), v["amodal"])
    with open(os.path.join(out, "templates.json"), "w") as f:
        json.dump([{"image": f"template_{i}.png", "intrinsics": intrinsics(v["K"]),
                    "T_object_to_camera": pose(v["R"], v["t"])} for i, v in enumerate(views)], f, indent=1)

    s = dataset.scene(rng, obj, SCENE)
    save(os.path.join(out, "scene.png"), s["rgb"])
    save_mask(os.path.join(out, "truth", "scene_amodal.png"), s["amodal"])
    x0, y0, x1, y1 = (int(c) for c in s["box"])
    # A square box like the training crops: the object's box side times 1.2, centred.
    cx, cy, half = (x0 + x1) / 2, (y0 + y1) / 2, max(x1 - x0, y1 - y0) * 0.6
    box = [round(cx - half), round(cy - half), round(cx - half) + round(2 * half), round(cy - half) + round(2 * half)]
    with open(os.path.join(out, "scene.json"), "w") as f:
        json.dump({"intrinsics": intrinsics(s["K"]), "box": box, "object_bbox": [x0, y0, x1, y1],
                   "visible_fraction": float(s["modal"].sum() / max(1, s["amodal"].sum())),
                   "T_object_to_camera": pose(s["R"], s["t"])}, f, indent=1)


if __name__ == "__main__":
    main()
