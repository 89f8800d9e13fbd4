#!/usr/bin/python3
"""Pretrains the small ViT backbone for dense correspondence, as a stand-in for the
pretrained DINOv2 that the paper freezes and that is not available here (docs/training.md,
"A backbone pretrained here").

  pretrain_backbone.py --data train.npz --out backbone.pt [--steps N] [--heldout heldout.npz]

Objective: two views of one object; a patch token of the first view is pulled towards the
token of the second view that sees the same surface (known from the ground-truth object-frame
pointmaps) and pushed from every other token of that view (InfoNCE on cosine similarity,
both directions). Writes the backbone's state dict (keys `backbone.*`, as in the model) to
--out; train.py --backbone loads and freezes it. Prints the top-1 correspondence accuracy on
the training pairs and, with --heldout, on held-out objects. Options --device, --amp, --workers, --resume,
--max-minutes, --time-schedule as in train.py
(runtime.py); OUT.ckpt is the checkpoint (backbone, optimizer, step, RNG states).
"""
import argparse
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import train as tr  # noqa: E402

TEMPERATURE = 0.1
MIN_COVER = 0.25   # a token has a surface point if >= 25 % of its pixels see the object


def token_points(pointmap, modal, P):
    """Per patch token: mean object-frame point of its object pixels, and whether it has
    enough of them. pointmap [S,S,3], modal [S,S] -> points [g*g,3], valid [g*g]."""
    S = modal.shape[0]
    g = S // P
    m = modal.reshape(g, P, g, P).astype(np.float64)
    p = pointmap.astype(np.float64).reshape(g, P, g, P, 3)
    cover = m.sum((1, 3))
    pts = (p * m[..., None]).sum((1, 3)) / np.maximum(cover, 1)[..., None]
    return pts.reshape(g * g, 3), (cover >= MIN_COVER * P * P).reshape(g * g)


def correspondences(pts_a, valid_a, pts_b, valid_b):
    """For each valid token of view a, the valid token of view b nearest in 3D, if it is
    within 1.5 token spacings of view b (else the surface is not seen in b): target [g*g],
    -1 where there is none."""
    target = np.full(len(pts_a), -1)
    ib = np.flatnonzero(valid_b)
    if len(ib) < 2 or not valid_a.any():
        return target
    pb = pts_b[ib]
    dbb = np.linalg.norm(pb[:, None] - pb[None], axis=-1)
    np.fill_diagonal(dbb, np.inf)
    radius = 1.5 * np.median(dbb.min(1))
    ia = np.flatnonzero(valid_a)
    dab = np.linalg.norm(pts_a[ia][:, None] - pb[None], axis=-1)
    near = dab.argmin(1)
    ok = dab[np.arange(len(ia)), near] <= radius
    target[ia[ok]] = ib[near[ok]]
    return target


def sample_pairs(d, rng, pairs, P, augment):
    """`pairs` random view pairs of random objects: images [2*pairs,S,S,3] (a0, b0, a1, ...),
    targets [2*pairs, g*g] (a -> b and b -> a)."""
    imgs, targets = [], []
    for _ in range(pairs):
        o = rng.integers(d["rgb"].shape[0])
        va, vb = rng.choice(d["rgb"].shape[1], 2, replace=False)
        views = []
        for v in (va, vb):
            img = d["rgb"][o, v].astype(np.float64) / 255
            maps = [d["modal"][o, v], d["pointmap"][o, v].astype(np.float32)]
            if augment:
                img = tr.augment_pixels(img, rng)
                img, maps = tr.augment_template(img, maps, rng)
            imgs.append(img)
            views.append(token_points(maps[1], maps[0] > 0.5, P))
        (pa, ma), (pb, mb) = views
        targets += [correspondences(pa, ma, pb, mb), correspondences(pb, mb, pa, ma)]
    return torch.tensor(np.stack(imgs), dtype=torch.float32), torch.tensor(np.stack(targets))


class PairBatches(torch.utils.data.Dataset):
    """Item k = the view pairs of step k, drawn from SeedSequence([seed, k]) (the same for
    any number of data workers, and after a resume)."""

    def __init__(self, d, seed, pairs, P):
        self.d, self.seed, self.pairs, self.P = d, seed, pairs, P

    def __len__(self):
        return 2**62

    def __getitem__(self, step):
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(step)]))
        return sample_pairs(self.d, rng, self.pairs, self.P, True)


def pair_loss(model, images, targets, amp="off"):
    """Mean InfoNCE over the tokens that have a correspondence, and their top-1 accuracy.
    With amp='bf16' the backbone runs under autocast; similarities and loss in float32."""
    with tr.rt.autocast(images.device, amp):
        f = model.features(images, {})
    f = F.normalize(f.float(), dim=-1)
    fa, fb = f[0::2], f[1::2]
    logits = torch.cat([fa @ fb.transpose(1, 2), fb @ fa.transpose(1, 2)]) / TEMPERATURE
    t = torch.cat([targets[0::2], targets[1::2]])
    keep = t >= 0
    if not keep.any():
        return logits.sum() * 0, 0.0
    lg, tt = logits[keep], t[keep]
    return F.cross_entropy(lg, tt), float((lg.argmax(-1) == tt).float().mean())


def heldout_top1(model, h, P, device, amp="off", batches=4, pairs=16):
    """Top-1 token correspondence on held-out objects: the same `batches` x `pairs` view
    pairs of split h every time (fixed seed, no augmentation)."""
    rng = np.random.default_rng(12345)
    with torch.no_grad():
        return float(np.mean([pair_loss(model, *[x.to(device) for x in sample_pairs(h, rng, pairs, P, False)],
                                        amp)[1] for _ in range(batches)]))


RESUME_KEYS = ("steps", "pairs", "lr", "warmup", "seed", "patch", "vit_dim", "vit_depth", "amp", "time_schedule")


def main(argv=None):
    rt = tr.rt
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True, help="backbone state dict (.pt)")
    ap.add_argument("--heldout", help="a held-out split, for the accuracy printout")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--pairs", type=int, default=8, help="view pairs per step (the batch: 2 x pairs images)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--log-every", type=int, default=100)
    ap.add_argument("--save-every", type=int, default=1000, help="write OUT.ckpt (for --resume) every N steps")
    tr.add_time_options(ap, "stop after this wall time, writing OUT.ckpt and OUT; the schedule still spans "
                        "--steps (unless --time-schedule)")
    ap.add_argument("--stop-after", type=int, default=0,
                    help="stop after this step, writing OUT.ckpt (and OUT); the schedule still spans --steps")
    ap.add_argument("--patch", type=int, default=8)
    ap.add_argument("--vit-dim", type=int, default=64)
    ap.add_argument("--vit-depth", type=int, default=4)
    rt.add_device_options(ap)
    ap.add_argument("--resume", nargs="?", const="", metavar="CKPT",
                    help="continue exactly from CKPT (without a value: OUT.ckpt if it exists)")
    a = ap.parse_args(argv)
    dev = rt.resolve_device(a.device)
    if a.workers < 0:
        rt.fail("--workers must be >= 0")
    tr.check_time_options(a)
    torch.set_num_threads(a.threads)
    d = dict(np.load(a.data))
    h = dict(np.load(a.heldout)) if a.heldout else None
    S = d["rgb"].shape[2]
    model = tr.init_model(tr.small_arch(S, a.patch, a.vit_dim, a.vit_depth, a.vit_dim), a.seed).to(dev)
    params = list(model.backbone.parameters())
    opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=0.05)
    backbone = lambda: {k: v for k, v in model.state_dict().items() if k.startswith("backbone.")}  # noqa: E731
    acc, start, ckpt, last = {"loss": [], "acc": []}, 0, a.out + ".ckpt", {}
    if a.resume is not None and (a.resume or os.path.exists(ckpt)):
        src = a.resume or ckpt
        c = rt.load_checkpoint(src, dev)
        old = c.get("args", {})
        differ = [k for k in RESUME_KEYS if k in old and old[k] != getattr(a, k)]
        if differ:
            rt.fail(f"--resume {src}: options differ from the run that wrote it: " + ", ".join(differ))
        model.load_state_dict(c["model"], strict=False)  # the backbone; the rest is unused here
        opt.load_state_dict(c["opt"])
        rt.set_rng_states(c["rng"])
        acc, start = c["acc"], c["step"]
        print(f"resumed from {src} at step {start}", flush=True)
    print(f"device {dev}, amp {a.amp}, workers {a.workers}, pairs {a.pairs}, S={S}", flush=True)
    t0 = time.time()
    batches = rt.loader(PairBatches(d, a.seed, a.pairs, a.patch), start, a.steps, a.workers, dev)
    done = start
    for step, (images, targets) in zip(range(start, a.steps), batches):
        t_step = time.time()
        images, targets = images.to(dev, non_blocking=True), targets.to(dev, non_blocking=True)
        for g in opt.param_groups:
            g["lr"] = tr.lr_at(step, a.steps, a.lr, a.warmup, tr.time_fraction(a, t0))
        loss, top1 = pair_loss(model, images, targets, a.amp)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        acc["loss"].append(float(loss))
        acc["acc"].append(top1)
        done = step + 1
        stop = 0 < a.stop_after <= done or tr.past_time(a, t0, t_step)
        if done % a.log_every == 0 or done == a.steps or stop:
            last = {"loss": float(np.mean(acc["loss"])), "top1": float(np.mean(acc["acc"]))}
            line = f"step {done} loss {last['loss']:.4f} top1 {last['top1']:.3f}"
            if h is not None:
                last["heldout_top1"] = heldout_top1(model, h, a.patch, dev, a.amp)
                line += f" heldout_top1 {last['heldout_top1']:.3f}"
            dt = time.time() - t0
            print(line + f" seconds {dt:.0f} steps/s {(done - start) / max(dt, 1e-9):.2f}", flush=True)
            acc = {"loss": [], "acc": []}
        if done % a.save_every == 0 or done == a.steps or stop:
            rt.save_checkpoint(ckpt, backbone(), opt, done, acc=acc, args=vars(a))
        if stop:
            print(f"stopped at step {done} (--stop-after {a.stop_after}, --max-minutes {a.max_minutes})", flush=True)
            break
    tmp = a.out + ".tmp"
    torch.save({k: v.cpu() for k, v in backbone().items()}, tmp)
    os.replace(tmp, a.out)
    dt = time.time() - t0
    print(f"done: {a.out} ({dt:.0f} s)")
    return {"model": model, "steps": done, "seconds": dt, "steps_per_s": (done - start) / max(dt, 1e-9), **last}


if __name__ == "__main__":
    main()
