"""Synthetic object-centric data for NeMO training (paper, supplementary: Synthetic
Training Data Generation, Training Details, Initial NeMO Space).

A split holds `objects` random textured shapes; per object `views` square crops of side S
centred on it (random pose, distance, crop jitter, background, distractors behind and an
occluder in front with probability 0.4) and `empties` crops of the same kind of scene
without the object. Held-out split: other seeds and the texture families of
render.HELDOUT_TEXTURES only, so its shapes and textures never occur in training.
Everything is deterministic from the seed (numpy Generator per object).
With --photos DIR (issue 33), a share --photo-share of the objects is textured from
photographs and the same share of the backgrounds is a photograph: a held-out object's from
DIR/heldout, everything else (training objects, distractors, occluders, backgrounds) from
DIR/train, two disjoint lists (photos/README.md).

  dataset.py OUT.npz --split train|heldout --objects N --views V --empties E --size S --seed K
             [--scenes N --scene-size W]   (held-out: full W x W scenes for detection)
             [--workers N]                 (render in N processes; the same arrays for any N)
             [--photos DIR --photo-share X]
"""
import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import render as rd  # noqa: E402

SURFACE_SAMPLES = 2048
NO_PHOTOS = ((), 0.0)


def photo_lists(photos, split):
    """photos = None or (folder, share) -> ((the split's own photographs, share), (the
    training photographs, share)): the first for the split's objects, the second for
    distractors, occluders and backgrounds; NO_PHOTOS twice without photographs."""
    if not photos:
        return NO_PHOTOS, NO_PHOTOS
    folder, share = photos
    return (rd.load_photos(folder, split), share), (rd.load_photos(folder, "train"), share)


def view(rng, target, S, with_target=True, photos=NO_PHOTOS):
    """One crop: dict rgb, modal, amodal, pointmap, K, R, t (object-to-camera). photos:
    (training photographs, share) for the distractors, occluder and background."""
    R = rd.random_rotation(rng)
    z = rng.uniform(3.0, 6.0)
    t = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), z])
    margin = rng.uniform(1.05, 1.35)
    f = S / 2 * math.sqrt(z * z - 1) / margin  # bounding sphere (radius <= 1) fills ~1/margin
    jit = rng.uniform(-0.06, 0.06, 2) * S
    K = np.array([[f, 0, S / 2 - f * t[0] / z + jit[0]], [0, f, S / 2 - f * t[1] / z + jit[1]], [0, 0, 1]])
    items = [(target if with_target else None, R, t)]
    for _ in range(rng.integers(0, 4)):  # distractors behind, somewhere in the crop
        zd = z + rng.uniform(0.5, 4.0)
        off = rng.uniform(-0.6, 0.6, 2) * zd * S / f
        items.append((rd.random_object(rng, rd.TRAIN_TEXTURES, *photos), rd.random_rotation(rng),
                      np.array([t[0] / z * zd + off[0], t[1] / z * zd + off[1], zd])))
    if rng.random() < 0.4:  # an occluder in front, scaled down, over part of the target
        zo = z - rng.uniform(1.2, 2.0)
        occ = rd.random_object(rng, rd.TRAIN_TEXTURES, *photos)
        s = rng.uniform(0.25, 0.5)
        occ = rd.Mesh(occ.V * s, occ.F, occ.texture, occ.kind)
        off = rng.uniform(-0.45, 0.45, 2) * zo * S / f * 0.8
        items.append((occ, rd.random_rotation(rng),
                      np.array([t[0] / z * zo + off[0], t[1] / z * zo + off[1], zo])))
    light = rng.normal(size=3)
    light /= np.linalg.norm(light)
    rgb, modal, amodal, pts = rd.render(K, S, S, rd.random_background(rng, S, S, *photos), items, light)
    return dict(rgb=rgb, modal=modal, amodal=amodal, pointmap=pts, K=K, R=R, t=t)


def scene(rng, target, W, photos=NO_PHOTOS):
    """A full scene for detection, W x W: the target once, somewhere away from the border
    (its bounding sphere spans 30-45 % of the side), 2..3 distractors at similar depths
    anywhere, an occluder in front with probability 0.3. Returns the view dict plus the
    target's amodal box [x0, y0, x1, y1) (pixels). photos as in view()."""
    R = rd.random_rotation(rng)
    z = rng.uniform(3.0, 5.0)
    frac = rng.uniform(0.30, 0.45)
    f = frac * W / 2 * math.sqrt(z * z - 1)
    K = np.array([[f, 0, W / 2], [0, f, W / 2], [0, 0, 1]])
    at = lambda u, v, depth: np.array([(u - W / 2) * depth / f, (v - W / 2) * depth / f, depth])  # noqa: E731
    u, v = rng.uniform(0.32, 0.68, 2) * W
    items = [(target, R, at(u, v, z))]
    for _ in range(rng.integers(2, 4)):
        items.append((rd.random_object(rng, rd.TRAIN_TEXTURES, *photos), rd.random_rotation(rng),
                      at(*(rng.uniform(0.1, 0.9, 2) * W), z + rng.uniform(-0.5, 1.5))))
    if rng.random() < 0.3:
        occ = rd.random_object(rng, rd.TRAIN_TEXTURES, *photos)
        s = rng.uniform(0.25, 0.45)
        items.append((rd.Mesh(occ.V * s, occ.F, occ.texture, occ.kind), rd.random_rotation(rng),
                      at(u + rng.uniform(-0.15, 0.15) * W, v + rng.uniform(-0.15, 0.15) * W,
                         z - rng.uniform(1.2, 2.0))))
    light = rng.normal(size=3)
    light /= np.linalg.norm(light)
    rgb, modal, amodal, pts = rd.render(K, W, W, rd.random_background(rng, W, W, *photos), items, light)
    ys, xs = np.nonzero(amodal)
    box = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]) if len(xs) else np.zeros(4, int)
    return dict(rgb=rgb, modal=modal, amodal=amodal, K=K, R=R, t=items[0][2], box=box)


def _map(fn, jobs, workers, deadline=None, minimum=1):
    """[fn(j) for j in jobs], in `workers` processes when workers > 1 (results in order; every
    job seeds its own generator, so the output does not depend on the worker count). With a
    deadline (time.time() value), the results finished by then, in order, and at least
    `minimum`: a prefix of the full list, the same for any worker count."""
    out = []
    late = lambda: deadline is not None and len(out) >= minimum and time.time() > deadline  # noqa: E731
    if workers <= 1:
        for j in jobs:
            if late():
                break
            out.append(fn(j))
        return out
    import multiprocessing as mp
    with mp.get_context("fork").Pool(workers) as pool:
        for r in pool.imap(fn, jobs, chunksize=1):
            if late():
                break  # leaving the with block terminates the workers
            out.append(r)
    return out


def _scenes_of(job):
    o, child, count, W, seed, photos = job
    own, others = photo_lists(photos, "heldout")
    obj = rd.random_object(np.random.default_rng(child), rd.HELDOUT_TEXTURES, *own)  # same draw as make_split
    rng = np.random.default_rng(np.random.SeedSequence([seed, 2, o]))
    return [scene(rng, obj, W, others) for _ in range(count)]


def make_scenes(objects, count, W, seed, workers=1, photos=None):
    """`count` detection scenes of each held-out object (the objects of make_split's
    held-out split with the same seed and photos, from a separate stream)."""
    base = np.random.SeedSequence([seed, 1])
    out = {k: [] for k in ("scene_rgb", "scene_K", "scene_R", "scene_t", "scene_box", "scene_visible")}
    jobs = [(o, child, count, W, seed, photos) for o, child in enumerate(base.spawn(objects))]
    for sc in _map(_scenes_of, jobs, workers):
        out["scene_rgb"].append(np.stack([to_u8(x["rgb"]) for x in sc]))
        for k in ("K", "R", "t", "box"):
            out["scene_" + k].append(np.stack([x[k] for x in sc]))
        out["scene_visible"].append(np.array([x["modal"].sum() / max(1, x["amodal"].sum()) for x in sc]))
    return {k: np.stack(v) for k, v in out.items()}


def _split_object(job):
    """One object of a split and its views (numpy generator from its own SeedSequence)."""
    child, split, views, empties, S, photos = job
    own, others = photo_lists(photos, split)
    rng = np.random.default_rng(child)
    obj = rd.random_object(rng, rd.TRAIN_TEXTURES if split == "train" else rd.HELDOUT_TEXTURES, *own)
    vs = []
    while len(vs) < views:  # keep views where at least 40 % of the object is visible
        v = view(rng, obj, S, photos=others)
        if v["amodal"].sum() > 0 and v["modal"].sum() >= 0.4 * v["amodal"].sum():
            vs.append(v)
    out = {k: np.stack([v[k] for v in vs]) for k in ("modal", "amodal", "K", "R", "t")}
    out["rgb"] = np.stack([to_u8(v["rgb"]) for v in vs])
    out["pointmap"] = np.stack([v["pointmap"] for v in vs]).astype(np.float16)
    out["empty"] = (np.stack([to_u8(view(rng, obj, S, False, others)["rgb"]) for _ in range(empties)])
                    if empties else np.zeros((0, S, S, 3), np.uint8))
    out["surface"] = obj.sample_surface(SURFACE_SAMPLES, rng).astype(np.float32)
    out["kind"] = obj.kind
    return out


def make_split(split, objects, views, empties, S, seed, workers=1, photos=None, deadline=None):
    """Arrays of a split (uint8 images, bool masks, float16 pointmaps); `workers` processes
    render the objects (the same arrays for any count). photos: None or (folder, share).
    deadline (a time.time() value): stop there with the objects done, at least 2 (the
    first ones of the full split)."""
    # Held-out objects come from another seed stream than any training object.
    base = np.random.SeedSequence([seed, 0 if split == "train" else 1])
    jobs = [(c, split, views, empties, S, photos) for c in base.spawn(objects)]
    per = _map(_split_object, jobs, workers, deadline, minimum=min(2, objects))
    return {k: np.stack([o[k] for o in per]) for k in per[0]}


def to_u8(rgb):
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--split", choices=("train", "heldout"), default="train")
    ap.add_argument("--objects", type=int, default=64)
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--empties", type=int, default=4)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=0, help="held-out only: detection scenes per object")
    ap.add_argument("--scene-size", type=int, default=160)
    ap.add_argument("--workers", type=int, default=1, help="render in N processes (same output for any N)")
    ap.add_argument("--photos", help="folder with train/ and heldout/ photographs (photos/README.md)")
    ap.add_argument("--photo-share", type=float, default=0.5,
                    help="with --photos: share of objects and backgrounds textured from photographs")
    a = ap.parse_args()
    if a.scenes and a.split != "heldout":
        ap.error("--scenes is for the held-out split")
    if not 0 <= a.photo_share <= 1:
        ap.error("--photo-share must be in [0, 1]")
    photos = (os.path.abspath(a.photos), a.photo_share) if a.photos else None
    t0 = time.time()
    d = make_split(a.split, a.objects, a.views, a.empties, a.size, a.seed, a.workers, photos)
    if a.scenes:
        d.update(make_scenes(a.objects, a.scenes, a.scene_size, a.seed, a.workers, photos))
    np.savez_compressed(a.out, **d, split=a.split, seed=a.seed)
    print(f"wrote {a.out}: {a.objects} objects x {a.views} views + {a.empties} empties, "
          f"S={a.size}, {time.time() - t0:.1f} s")


if __name__ == "__main__":
    main()
