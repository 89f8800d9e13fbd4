"""A small numpy ray caster of textured triangle meshes, for synthetic NeMO training data.

Shapes: boxes, cylinders and extruded star-shaped polygons (triangle meshes in object
units, centred near the origin). Textures are solid (a function of the object-frame 3D
point), so every pixel's colour and its ground-truth object coordinate come from the same
hit point. Cameras are pinhole with OpenCV conventions: pixel index (u, v) is the
coordinate (u, v) (no +0.5), which is also how the engine maps crop pixels to 2D points
(reference-model.md s.8). Lighting: ambient + Lambertian from a per-image direction,
flat-shaded by triangle normals. Optionally (issue 33) a share of the objects and
backgrounds takes its texture from photographs (photos/, made by photos/make_photos.py).
"""
import functools
import glob
import math
import os

import cv2
import numpy as np


# ---------------------------------------------------------------- meshes
class Mesh:
    """Triangles V[F] in object units; `texture(p [n,3]) -> rgb [n,3]` in [0,1]."""

    def __init__(self, V, F, texture, kind):
        self.V = np.asarray(V, np.float64)
        self.F = np.asarray(F, np.int64)
        self.texture = texture
        self.kind = kind
        tri = self.V[self.F]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.area = 0.5 * np.linalg.norm(n, axis=1)
        self.normals = n / np.maximum(2 * self.area[:, None], 1e-12)
        self.radius = float(np.linalg.norm(self.V, axis=1).max())

    def sample_surface(self, n, rng):
        """n points uniform on the surface (area-weighted triangles)."""
        idx = rng.choice(len(self.F), size=n, p=self.area / self.area.sum())
        a, b = rng.random((2, n, 1))
        flip = (a + b) > 1
        a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
        tri = self.V[self.F[idx]]
        return tri[:, 0] + a * (tri[:, 1] - tri[:, 0]) + b * (tri[:, 2] - tri[:, 0])


def prism(poly, h):
    """Triangles of the extrusion of a star-shaped (about the origin) polygon [k,2] to z in
    [-h/2, h/2]: fan caps around the centre vertex, two triangles per side wall."""
    k = len(poly)
    bot = np.c_[poly, np.full(k, -h / 2)]
    top = np.c_[poly, np.full(k, h / 2)]
    V = np.vstack([bot, top, [[0, 0, -h / 2]], [[0, 0, h / 2]]])
    cb, ct = 2 * k, 2 * k + 1
    F = []
    for i in range(k):
        j = (i + 1) % k
        F += [[cb, j, i], [ct, k + i, k + j], [i, j, k + j], [i, k + j, k + i]]
    return V, F


def box_mesh(half, texture):
    x, y, z = half
    V = np.array([[sx * x, sy * y, sz * z] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    F = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return Mesh(V, F, texture, "box")


def cylinder_mesh(r, h, texture, segments=24):
    ang = np.arange(segments) * 2 * math.pi / segments
    V, F = prism(np.c_[r * np.cos(ang), r * np.sin(ang)], h)
    return Mesh(V, F, texture, "cylinder")


def extrusion_mesh(radii, h, texture):
    ang = np.arange(len(radii)) * 2 * math.pi / len(radii)
    V, F = prism(np.c_[radii * np.cos(ang), radii * np.sin(ang)], h)
    return Mesh(V, F, texture, "extrusion")


# ---------------------------------------------------------------- textures
TRAIN_TEXTURES = ("checker", "stripes", "waves", "dots")
HELDOUT_TEXTURES = ("rings", "cells")


def random_rotation(rng):
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def make_texture(family, rng):
    """A random solid texture of one family: two or three colours mixed by a pattern, times
    a low-frequency ramp along a random direction (breaks the shapes' symmetries)."""
    cols = rng.random((3, 3)) * 0.85 + 0.1
    Rt = random_rotation(rng)
    freq = rng.uniform(2.0, 6.0)
    ramp_dir = rng.normal(size=3)
    ramp_dir /= np.linalg.norm(ramp_dir)
    seeds = rng.uniform(-1, 1, (12, 3))
    seed_cols = rng.random((12, 3)) * 0.85 + 0.1
    phases = rng.uniform(0, 2 * math.pi, 3)
    centre = rng.uniform(-0.5, 0.5, 3)

    def tex(p):
        q = p @ Rt.T
        if family == "checker":
            a = (np.floor(q * freq).sum(1) % 2)[:, None]
            c = cols[0] * a + cols[1] * (1 - a)
        elif family == "stripes":
            a = (np.sin(q[:, 0] * freq * 3 + phases[0]) > 0)[:, None].astype(float)
            c = cols[0] * a + cols[1] * (1 - a)
        elif family == "waves":
            a = 0.5 + 0.5 * np.sin(q[:, 0] * freq + phases[0]) * np.cos(q[:, 1] * freq + phases[1])
            b = 0.5 + 0.5 * np.sin(q[:, 2] * freq * 1.7 + phases[2])
            c = cols[0] * a[:, None] + cols[1] * (1 - a[:, None]) * b[:, None] + cols[2] * (1 - b[:, None]) * 0.5
        elif family == "dots":
            f = (q * freq) % 1 - 0.5
            a = ((f * f).sum(1) < 0.12)[:, None].astype(float)
            c = cols[0] * a + cols[1] * (1 - a)
        elif family == "rings":
            a = (np.sin(np.linalg.norm(q - centre, axis=1) * freq * 4) > 0)[:, None].astype(float)
            c = cols[0] * a + cols[1] * (1 - a)
        elif family == "cells":
            c = seed_cols[np.argmin(((q[:, None] - seeds[None]) ** 2).sum(-1), axis=1)]
        else:
            raise ValueError(f"unknown texture family {family}")
        return np.clip(c * (0.75 + 0.25 * (p @ ramp_dir)[:, None]), 0, 1)

    return tex


def photo_texture(photo, rng):
    """A solid texture from a photograph [h,w,3] in [0,1]: the object-frame point, turned
    by a random rotation, is projected from the origin onto the cube around it (the face of
    its largest coordinate; our shapes are star-shaped about the origin, so this is
    one-to-one on their surfaces); each of the six faces shows its own random square window
    of the photograph, 30-70 % of its shorter side."""
    h, w = photo.shape[:2]
    Rt = random_rotation(rng)
    side = rng.uniform(0.3, 0.7, 6) * min(h, w)
    corner = rng.random((6, 2)) * (np.array([w, h]) - side[:, None])

    def tex(p):
        q = p @ Rt.T
        axis = np.abs(q).argmax(1)
        face = 2 * axis + (q[np.arange(len(q)), axis] > 0)
        uv = np.stack([np.where(axis == 0, q[:, 1], q[:, 0]), np.where(axis == 2, q[:, 1], q[:, 2])], 1)
        uv = uv / np.maximum(np.abs(q).max(1), 1e-9)[:, None]            # [-1, 1]
        xy = corner[face] + (uv + 1) / 2 * side[face, None]
        return bilinear(photo, xy[:, 0], xy[:, 1])

    return tex


def bilinear(img, x, y):
    """img [h,w,3] at float pixel coordinates x, y [n] (clamped to the image)."""
    h, w = img.shape[:2]
    x, y = np.clip(x, 0, w - 1.001), np.clip(y, 0, h - 1.001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    bottom = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


PHOTO_SPLITS = ("train", "heldout")


@functools.lru_cache(maxsize=4)
def load_photos(folder, split):
    """The photographs of folder/split/*.jpg (sorted by name) as float32 RGB in [0,1],
    high-pass boosted (the detail above a Gaussian of sigma 3 px doubled, clipped) so that small
    patches stay distinct. Cached per process (dataset.py's workers load them once)."""
    if split not in PHOTO_SPLITS:
        raise ValueError(f"photo split {split!r}: expected one of {PHOTO_SPLITS}")
    paths = sorted(glob.glob(os.path.join(folder, split, "*.jpg")))
    if not paths:
        raise FileNotFoundError(f"{folder}/{split}: no .jpg photographs")
    out = []
    for path in paths:
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: not a readable image")
        img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255
        img = np.clip(img + 1.0 * (img - cv2.GaussianBlur(img, (0, 0), 3.0)), 0, 1)
        out.append(img)
    return tuple(out)


def random_object(rng, textures, photos=(), photo_share=0.0):
    """One random textured shape (max radius about 1); with photographs, a share
    photo_share of them is textured from one of them (no extra draws without photos, so
    the procedural-only data stay as they were)."""
    if len(photos) and rng.random() < photo_share:
        tex = photo_texture(photos[rng.integers(len(photos))], rng)
    else:
        tex = make_texture(textures[rng.integers(len(textures))], rng)
    kind = rng.integers(3)
    if kind == 0:
        half = rng.uniform(0.25, 0.8, 3)
        return box_mesh(half / np.linalg.norm(half), tex)
    if kind == 1:
        r, h = rng.uniform(0.3, 0.8), rng.uniform(0.4, 1.6)
        s = math.hypot(r, h / 2)
        return cylinder_mesh(r / s, h / s, tex)
    radii = rng.uniform(0.35, 1.0, rng.integers(5, 10))
    h = rng.uniform(0.3, 1.2)
    s = math.hypot(radii.max(), h / 2)
    return extrusion_mesh(radii / s, h / s, tex)


# ---------------------------------------------------------------- ray casting
def cast(mesh, R, t, rays, chunk=4096):
    """Rays from the camera origin with directions rays [N,3] (camera frame) against the
    mesh at object-to-camera (R, t). Returns depth along the ray [N] (inf: miss), triangle
    index [N] and the object-frame hit point [N,3]."""
    o = -R.T @ t                      # camera centre in object coordinates
    d = rays @ R                      # directions in object coordinates
    tri = mesh.V[mesh.F]
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    N = len(rays)
    best = np.full(N, np.inf)
    idx = np.full(N, -1)
    s = o[None] - v0                  # [M,3]
    for a in range(0, N, chunk):
        dd = d[a:a + chunk]
        p = np.cross(dd[:, None], e2[None])                    # [n,M,3]
        det = (p * e1[None]).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            u = (p * s[None]).sum(-1) * inv
            qv = np.cross(s, e1)                               # [M,3]
            v = (dd @ qv.T) * inv
            tt = (e2 * qv).sum(-1)[None] * inv
            ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (tt > 1e-9)
        tt = np.where(ok, tt, np.inf)
        j = np.argmin(tt, axis=1)
        best[a:a + chunk] = tt[np.arange(len(dd)), j]
        idx[a:a + chunk] = np.where(np.isfinite(best[a:a + chunk]), j, -1)
    return best, idx, o[None] + np.where(np.isfinite(best), best, 0)[:, None] * d


def pixel_rays(K, H, W):
    ys, xs = np.mgrid[0:H, 0:W]
    pix = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3).astype(np.float64)
    return pix @ np.linalg.inv(K).T


def render(K, H, W, background, items, light):
    """Renders items = [(mesh, R, t), ...] over background [H,W,3]. Item 0 is the target
    (None: no target). Returns rgb, modal, amodal masks and the target's object-frame
    pointmap (amodal: also where it is occluded; zero outside)."""
    rays = pixel_rays(K, H, W)
    depth = np.full(H * W, np.inf)
    colour = background.reshape(-1, 3).copy()
    owner = np.full(H * W, -1)
    amodal = np.zeros(H * W, bool)
    pts = np.zeros((H * W, 3))
    for k, (mesh, R, t) in enumerate(items):
        if mesh is None:
            continue
        sel = _candidates(mesh, R, t, K, H, W)
        if not sel.any():
            continue
        dep, tri, p = cast(mesh, R, t, rays[sel])
        zdep = dep * rays[sel, 2]     # depth along the optical axis, comparable across items
        hit = np.isfinite(dep)
        ids = np.flatnonzero(sel)
        if k == 0:
            amodal[ids[hit]] = True
            pts[ids[hit]] = p[hit]
        front = hit & (zdep < depth[ids])
        fi = ids[front]
        depth[fi] = zdep[front]
        owner[fi] = k
        n_cam = mesh.normals[tri[front]] @ R.T
        shade = 0.35 + 0.65 * np.abs(n_cam @ light)
        colour[fi] = mesh.texture(p[front]) * shade[:, None]
    modal = owner == 0
    return (colour.reshape(H, W, 3), modal.reshape(H, W), amodal.reshape(H, W),
            pts.reshape(H, W, 3))


def _candidates(mesh, R, t, K, H, W):
    """Pixels whose ray may hit the mesh: the projected bounding sphere's square (all
    pixels if the sphere reaches the camera plane)."""
    sel = np.zeros((H, W), bool)
    z = t[2]
    r = mesh.radius
    if z - r <= 1e-6:
        sel[:] = True
        return sel.reshape(-1)
    u, v = K[0, 0] * t[0] / z + K[0, 2], K[1, 1] * t[1] / z + K[1, 2]
    ext = max(K[0, 0], K[1, 1]) * r / (z - r) * (1 + abs(t[0]) / z + abs(t[1]) / z) + 2
    x0, x1 = int(max(0, math.floor(u - ext))), int(min(W, math.ceil(u + ext) + 1))
    y0, y1 = int(max(0, math.floor(v - ext))), int(min(H, math.ceil(v + ext) + 1))
    if x0 < x1 and y0 < y1:
        sel[y0:y1, x0:x1] = True
    return sel.reshape(-1)


def random_background(rng, H, W, photos=(), photo_share=0.0):
    """Smooth colour noise with random flat rectangles and discs; with photographs, a share
    photo_share of the backgrounds is a random window of one of them instead."""
    if len(photos) and rng.random() < photo_share:
        img = photos[rng.integers(len(photos))]
        h, w = img.shape[:2]
        side = int(rng.uniform(0.3, 1.0) * min(h, w))
        x, y = int(rng.integers(0, w - side + 1)), int(rng.integers(0, h - side + 1))
        return cv2.resize(img[y:y + side, x:x + side], (W, H), interpolation=cv2.INTER_AREA).astype(np.float64)
    g = rng.integers(2, 8)
    bg = cv2.resize(rng.random((g, g, 3)), (W, H), interpolation=cv2.INTER_CUBIC)
    bg = np.clip(bg, 0, 1) * rng.uniform(0.4, 1.0) + rng.uniform(0, 0.3)
    for _ in range(rng.integers(0, 6)):
        c = tuple(float(x) for x in rng.random(3))
        x, y = int(rng.integers(0, W)), int(rng.integers(0, H))
        s = int(rng.integers(W // 12, W // 3))
        if rng.random() < 0.5:
            cv2.rectangle(bg, (x, y), (x + s, y + int(rng.integers(W // 12, W // 3))), c, -1)
        else:
            cv2.circle(bg, (x, y), s // 2, c, -1)
    return np.clip(bg, 0, 1)
