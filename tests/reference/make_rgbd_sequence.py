"""The recorded RGB-D test sequence of `nemo track --depth` (tests/data/rgbd_sequence/): a
lumpy textured ellipsoid (curved everywhere, no symmetry: ICP's scale and pose are both
observable, which flat faces would not give) moving and turning in front of a wall, rendered with
train/render.py's ray caster along a known pose trajectory. Writes rgb/NNNNNN.png (8-bit),
depth/NNNNNN.png (16-bit, millimetres; 0 = no measurement) and poses.json (intrinsics,
each frame's object-to-camera pose in metres, the wall's depth and surface points of the
object in its frame, metres). Deterministic: run it again to check the committed files.

    /usr/bin/python3 tests/reference/make_rgbd_sequence.py tests/data/rgbd_sequence
"""
import json
import math
import os
import sys

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "train"))
import render  # noqa: E402

W, H, FRAMES = 128, 96, 6
K = np.array([[150.0, 0, 64.0], [0, 150.0, 48.0], [0, 0, 1]])
WALL = 0.9  # metres


def rot(axis, angle):
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    x = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * x + (1 - math.cos(angle)) * x @ x


def lumpy_ellipsoid(texture, rings=14, segments=28):
    """Semi-axes 5, 3.5 and 3 cm with three bumps of different sizes, as a triangle mesh."""
    V = [[0, 0, -1.0]]
    for i in range(1, rings):
        th = math.pi * i / rings
        for j in range(segments):
            ph = 2 * math.pi * j / segments
            V.append([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)])
    V.append([0, 0, 1.0])
    V = np.array(V)
    bump = np.ones(len(V))
    for c, h, w in (([0.6, 0.5, 0.4], 0.4, 6), ([-0.7, 0.1, -0.6], 0.3, 10), ([0.1, -0.8, 0.5], 0.5, 14)):
        bump += h * np.exp(-w * ((V - np.array(c)) ** 2).sum(1))
    V = V * bump[:, None] * np.array([0.05, 0.035, 0.03])
    F, top = [], len(V) - 1
    ring = lambda i, j: 1 + (i - 1) * segments + j % segments  # noqa: E731
    for j in range(segments):
        F.append([0, ring(1, j + 1), ring(1, j)])
        F.append([top, ring(rings - 1, j), ring(rings - 1, j + 1)])
        for i in range(1, rings - 1):
            F += [[ring(i, j), ring(i, j + 1), ring(i + 1, j + 1)], [ring(i, j), ring(i + 1, j + 1), ring(i + 1, j)]]
    return render.Mesh(V, F, texture, "ellipsoid")


def main(out):
    rng = np.random.default_rng(40)
    mesh = lumpy_ellipsoid(render.make_texture("checker", rng))
    background = np.clip(cv2.resize(rng.random((4, 4, 3)), (W, H), interpolation=cv2.INTER_CUBIC), 0, 1) * 0.6 + 0.2
    R0 = rot([0.3, 0.8, 0.5], 0.7)
    os.makedirs(os.path.join(out, "rgb"), exist_ok=True)
    os.makedirs(os.path.join(out, "depth"), exist_ok=True)
    poses = []
    for f in range(FRAMES):
        # 1 cm and 5 degrees per frame: a hand-held object in front of a 30 Hz camera.
        R = rot([0.2, 1.0, 0.1], 0.09 * f) @ R0
        t = np.array([-0.02 + 0.01 * f, 0.005 * f, 0.4 + 0.004 * f])
        rgb, modal, _, pts = render.render(K, H, W, background, [(mesh, R, t)], np.array([0.3, -0.4, -0.87]))
        cam = pts.reshape(-1, 3) @ R.T + t
        depth = np.where(modal.reshape(-1), cam[:, 2], WALL).reshape(H, W)
        holes = rng.random((H, W)) < 0.02  # sensors miss a few pixels
        mm = np.where(holes, 0, np.round(depth * 1000)).astype(np.uint16)
        name = "%06d.png" % f
        cv2.imwrite(os.path.join(out, "rgb", name), cv2.cvtColor((rgb * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR))
        cv2.imwrite(os.path.join(out, "depth", name), mm)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        poses.append({"image": name, "T_object_to_camera": [[round(float(v), 12) for v in row] for row in T]})
    points = mesh.sample_surface(300, rng)
    json.dump({"intrinsics": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], "depth_unit_m": 0.001, "wall_m": WALL,
               "frames": poses, "points": [[round(float(v), 6) for v in p] for p in points]},
              open(os.path.join(out, "poses.json"), "w"), indent=1)


if __name__ == "__main__":
    main(sys.argv[1])
