#!/usr/bin/python3
"""Trains a small NeMO with the reference model (tests/reference/nemo_ref.py) on synthetic
data (dataset.py), the way the paper trains the real one (Training, supplementary Losses,
Training Details, Data Augmentation, Initial NeMO Space); see docs/training.md.

  train.py --data train.npz --out DIR [--steps N] [--batch B] [--points M] [--seed K] ...

Writes DIR/model.safetensors (our weights format, config JSON in the metadata),
DIR/loss.csv, DIR/loss.png and DIR/checkpoint.pt (model + optimizer, for --resume).

nemo_ref.Model is written for inference (encode/decode run under no_grad and detach);
training reuses its modules and Model.decode's undecorated body (decode.__wrapped__),
and computes the encoder itself here, because L_chi needs the UDF gradient with
create_graph=True.
"""
import argparse
import csv
import json
import math
import os
import sys
import time

import cv2
import numpy as np
import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "tests", "reference"))
sys.path.insert(0, os.path.join(ROOT, "weights"))
sys.path.insert(0, HERE)
import nemo_ref as R  # noqa: E402
import render as rd  # noqa: E402
import safetensors_io as st  # noqa: E402
from convert_checkpoint import config_json  # noqa: E402

ALPHA, BETA = 1.0, 0.2   # paper, eq. total loss
TEMPLATES, QUERIES = 5, 5
EMPTY_QUERY = 0.3        # chance of a query being a crop without the object
NEAR_SURFACE = 1 / 3     # share of samples whose points lie near the surface
NEMO_EXTENT = 1 / 3      # anchor's surface points span 1/3 of [-1,1]^3 (max |coord|)


def small_arch(S=64, patch=8, vit_dim=64, vit_depth=4, d=64):
    """The configuration trained here (docs/training.md explains the sizes)."""
    return R.Arch(img_size=S, patch=patch, vit_dim=vit_dim, vit_depth=vit_depth, pos_grid=S // patch,
                  d=d, pos_enc_length=36, point_hidden=64, point_layers=4, udf_hidden=64,
                  udf_layers=4, encoder_layers=1, lifting_decoder_layers=1,
                  lifting_cross_attention_layers=1, lifting_self_attention_layers=1,
                  decoder_layers=2, cross_attention_layers=1, self_attention_layers=1,
                  norm_first=False, dpt_features=32, dpt_last_dim=16, out_channels=8,
                  depth_mode=("tanh", -1.0, 1.0), conf_mode=("tanh", 1.0, 2.0),
                  backbone_type="vits14")  # nominal: widths come from the shapes


# ---------------------------------------------------------------- samples
def nemo_frame(pointmap, modal, R_a, t_a):
    """Initial NeMO space of an anchor view: origin at the mean of its visible surface
    points (camera frame), axes of the anchor camera (OpenCV), scale so that those points
    reach NEMO_EXTENT in max-norm. Returns (A [3,3], b [3]): object point p -> A p + b."""
    cam = pointmap[modal].astype(np.float64) @ R_a.T + t_a
    c = cam.mean(0)
    s = NEMO_EXTENT / np.abs(cam - c).max()
    return s * R_a, s * (t_a - c)


def random_similarity(rng, max_deg=180.0, max_scale=0.25, max_shift=0.1):
    """The random rigid+scale transform of the NeMO points before the decoder. Rotation:
    uniform over SO(3), or with max_deg < 180 a uniform axis and an angle U(0, max_deg);
    scale U(1 - max_scale, 1 + max_scale); translation U(-max_shift, max_shift)^3 (the paper
    gives no ranges)."""
    if max_deg >= 180:
        R = rd.random_rotation(rng)
    else:
        axis = rng.normal(size=3)
        R = cv2.Rodrigues(axis / np.linalg.norm(axis) * math.radians(rng.uniform(0, max_deg)))[0]
    return rng.uniform(1 - max_scale, 1 + max_scale), R, rng.uniform(-max_shift, max_shift, 3)


def color_jitter(img, rng):
    """torchvision-style ColorJitter(0.5, 0.5, 0.5, 0.5), factors in random order."""
    ops = list(range(4))
    rng.shuffle(ops)
    for op in ops:
        gray = img @ np.array([0.299, 0.587, 0.114])
        if op == 0:
            img = img * rng.uniform(0.5, 1.5)
        elif op == 1:
            img = (img - gray.mean()) * rng.uniform(0.5, 1.5) + gray.mean()
        elif op == 2:
            img = (img - gray[..., None]) * rng.uniform(0.5, 1.5) + gray[..., None]
        else:
            hsv = cv2.cvtColor(np.clip(img, 0, 1).astype(np.float32), cv2.COLOR_RGB2HSV)
            hsv[..., 0] = (hsv[..., 0] + rng.uniform(-0.5, 0.5) * 360) % 360
            img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).astype(np.float64)
        img = np.clip(img, 0, 1)
    return img


def augment_pixels(img, rng):
    if rng.random() < 0.3:
        img = color_jitter(img, rng)
    if rng.random() < 0.1:
        img = np.repeat((img @ np.array([0.299, 0.587, 0.114]))[..., None], 3, -1)
    return img


def augment_template(img, maps, rng):
    """50 %: affine (<= 5 deg, 0.1 translation, 0.1 scale), ground-truth maps warped alike
    (nearest); 50 %: Gaussian noise with std in [0, 0.05]."""
    S = img.shape[0]
    if rng.random() < 0.5:
        M = cv2.getRotationMatrix2D((S / 2, S / 2), rng.uniform(-5, 5), rng.uniform(0.9, 1.1))
        M[:, 2] += rng.uniform(-0.1, 0.1, 2) * S
        img = cv2.warpAffine(img, M, (S, S), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        maps = [cv2.warpAffine(m.astype(np.float32), M, (S, S), flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0) for m in maps]
    if rng.random() < 0.5:
        img = np.clip(img + rng.normal(0, rng.uniform(0, 0.05), img.shape), 0, 1)
    return img, maps


class Sampler:
    """Object-centric samples from a dataset.py split."""

    def __init__(self, path, transform=(180.0, 0.25, 0.1), objects=0, fixed_anchor=False, augment=True):
        """transform: the ranges of T (random_similarity). The rest restricts the task, for
        the overfitting diagnosis of docs/training.md: objects > 0 uses only the first
        `objects`, fixed_anchor makes view 0 the anchor of every sample, augment=False
        switches the augmentations off."""
        self.transform, self.fixed_anchor, self.augment = transform, fixed_anchor, augment
        d = np.load(path)
        self.d = {k: d[k] for k in d.files}
        if objects > 0:
            self.d = {k: (v[:objects] if v.ndim else v) for k, v in self.d.items()}
        self.objects, self.views = self.d["rgb"].shape[:2]
        self.S = self.d["rgb"].shape[2]
        assert self.views >= TEMPLATES + QUERIES, f"{path}: needs >= 10 views per object"

    def sample(self, rng, n_points):
        """One sample: 5 templates (index 0 is the anchor) + 5 queries, all decoded."""
        d, o = self.d, rng.integers(self.objects)
        idx = rng.choice(self.views, TEMPLATES + QUERIES, replace=False)
        if self.fixed_anchor:
            others = idx[idx != 0][:TEMPLATES + QUERIES - 1]
            idx = np.concatenate([[0], others])
        a = idx[0]
        A, b = nemo_frame(d["pointmap"][o, a], d["modal"][o, a], d["R"][o, a], d["t"][o, a])
        s, Rt, tt = random_similarity(rng, *self.transform)
        imgs, modal, amodal, pts = [], [], [], []
        for k, v in enumerate(idx):
            img = d["rgb"][o, v].astype(np.float64) / 255
            m, am = d["modal"][o, v], d["amodal"][o, v]
            p = d["pointmap"][o, v].astype(np.float64) @ A.T + b          # NeMO frame
            p = np.clip(s * p @ Rt.T + tt, -1, 1)                           # after T
            if k >= TEMPLATES and rng.random() < EMPTY_QUERY:
                img = d["empty"][o, rng.integers(d["empty"].shape[1])].astype(np.float64) / 255
                m, am, p = np.zeros_like(m), np.zeros_like(am), np.zeros_like(p)
            maps = [m, am, p]
            if self.augment:
                img = augment_pixels(img, rng)
            if self.augment and k < TEMPLATES:
                img, maps = augment_template(img, maps, rng)
            imgs.append(img)
            modal.append(maps[0] > 0.5)
            amodal.append(maps[1] > 0.5)
            pts.append(maps[2])
        surf = d["surface"][o].astype(np.float64) @ A.T + b
        q = rng.uniform(-1, 1, (n_points, 3))
        if rng.random() < NEAR_SURFACE:
            q = np.clip(surf[rng.integers(len(surf), size=n_points)] + rng.normal(0, 0.03, (n_points, 3)), -1, 1)
        f32 = lambda x: torch.tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
        return dict(images=f32(np.stack(imgs)), modal=f32(np.stack(modal)), amodal=f32(np.stack(amodal)),
                    pointmap=f32(np.stack(pts)), points=f32(q), surface=f32(surf),
                    T=(float(s), f32(Rt), f32(tt)))


# ---------------------------------------------------------------- model and losses
def encode_train(model, templates, q):
    """NeMO of one object with gradients: (surface_points [n,3], features_3d [n,d])."""
    mem = model.nemo.cross_view_encoder(model.features(templates, {}))
    q = q.detach().clone().requires_grad_(True)
    dist, feats = model.udf(q, mem)
    (G,) = torch.autograd.grad(dist.sum(), q, create_graph=True)
    ghat = G / G.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return q - dist * ghat, feats


def surface_loss(surf, gt_surface):
    """L_chi: mean distance of the predicted surface points to the ground-truth surface
    points nearest to their sample points (closest point of the UDF)."""
    return (surf - gt_surface).norm(dim=-1).mean()


def mask_loss(logit, gt):
    """Equally weighted dice + BCE, per image, averaged. logit, gt [b,S,S]."""
    p = torch.sigmoid(logit).flatten(1)
    y = gt.flatten(1)
    dice = 1 - (2 * (p * y).sum(1) + 1) / (p.sum(1) + y.sum(1) + 1)
    bce = F.binary_cross_entropy_with_logits(logit.flatten(1), y, reduction="none").mean(1)
    return (dice + bce).mean()


def dense_losses(raw, pts3d, gt):
    """L_2D3D, L_certain, L_uncertain on the raw confidence channel C (raw[...,3]) as the
    paper defines them (weights 1 + exp C, tanh(exp C)); object pixels = modal mask.
    Per image, averaged over the images that have object (resp. background) pixels."""
    C = raw[..., 3].clamp(max=10.0)  # exp overflow guard; far above any useful value
    obj = gt["modal"]
    bg = 1 - obj
    n_obj, n_bg = obj.flatten(1).sum(1), bg.flatten(1).sum(1)
    has_obj, has_bg = n_obj > 0, n_bg > 0
    err = (pts3d - gt["pointmap"]).norm(dim=-1)
    l2d3d = ((1 + torch.exp(C)) * err * obj).flatten(1).sum(1) / n_obj.clamp(min=1)
    cert = ((1 - torch.tanh(torch.exp(C))) * obj).flatten(1).sum(1) / n_obj.clamp(min=1)
    unc = (torch.tanh(torch.exp(C)) * bg).flatten(1).sum(1) / n_bg.clamp(min=1)
    mean_over = lambda v, m: (v * m).sum() / m.sum().clamp(min=1)  # noqa: E731
    return mean_over(l2d3d, has_obj), mean_over(cert, has_obj), mean_over(unc, has_bg)


def step_losses(model, batch):
    """All losses of a batch of samples (dict of scalars, 'total' included)."""
    surf_l, feats_all, gts = [], [], {k: [] for k in ("modal", "amodal", "pointmap")}
    images = []
    for smp in batch:
        surf, feats = encode_train(model, smp["images"][:TEMPLATES], smp["points"])
        near = torch.cdist(smp["points"], smp["surface"]).argmin(dim=1)
        surf_l.append(surface_loss(surf, smp["surface"][near]))
        s, Rt, tt = smp["T"]
        upd = feats + model.point_encoder(s * surf @ Rt.T + tt)
        feats_all.append(upd[None].expand(len(smp["images"]), -1, -1))
        images.append(smp["images"])
        for k in gts:
            gts[k].append(smp[k])
    gt = {k: torch.cat(v) for k, v in gts.items()}
    dec = R.Model.decode.__wrapped__(model, torch.cat(images), torch.cat(feats_all))
    raw = dec["dpt.raw"]
    l2d3d, cert, unc = dense_losses(raw, dec["pts3d"], gt)
    L = {"chi": torch.stack(surf_l).mean(), "2d3d": l2d3d, "certain": cert, "uncertain": unc,
         "modal": mask_loss(raw[..., 6], gt["modal"]), "amodal": mask_loss(raw[..., 7], gt["amodal"])}
    L["total"] = ALPHA * (L["chi"] + L["2d3d"]) + BETA * (L["certain"] + L["uncertain"] + L["modal"] + L["amodal"])
    return L


def init_model(arch, seed):
    """torch default init, plus small random position embeddings and class token (the
    reference creates them as zeros, to be overwritten by pretrained values)."""
    torch.manual_seed(seed)
    model = R.Model(arch)
    with torch.no_grad():
        model.backbone.pos_embed.normal_(0, 0.02)
        model.backbone.cls_token.normal_(0, 0.02)
    return model


def freeze_backbone(model, state):
    """Loads `backbone.*` weights (all of them, nothing else) and stops their training."""
    own = {k for k in model.state_dict() if k.startswith("backbone.")}
    if set(state) != own:
        raise SystemExit(f"backbone file: keys differ from the model's: {sorted(set(state) ^ own)[:5]}")
    model.load_state_dict(state, strict=False)
    for p in model.backbone.parameters():
        p.requires_grad_(False)


def lr_at(step, steps, lr, warmup):
    """Linear warm-up, then cosine decay to 1 % of the peak."""
    if step < warmup:
        return lr * (step + 1) / warmup
    x = (step - warmup) / max(1, steps - warmup)
    return lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * x)))


def save_weights(model, path, dtype="BF16"):
    sd = model.state_dict()
    tensors = [(k, v.detach().to(torch.float32).contiguous()) for k, v in sd.items()]
    dtypes = {k: (dtype if v.is_floating_point() else "F32") for k, v in sd.items()}
    st.save(path, tensors, dtypes=dtypes,
            metadata={"format": "nemo-model", "config": config_json(model.arch.config())})


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    steps = [r["step"] for r in rows]
    fig, ax = plt.subplots(figsize=(8, 5))
    for k in ("total", "chi", "2d3d", "certain", "uncertain", "modal", "amodal"):
        ax.plot(steps, [r[k] for r in rows], label=k, lw=2 if k == "total" else 1)
    ax.set_xlabel("step")
    ax.set_ylabel("loss (running mean)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=2, help="samples (objects) per step")
    ap.add_argument("--points", type=int, default=512, help="NeMO points per sample (paper 1500)")
    ap.add_argument("--lr", type=float, default=4e-4)
    ap.add_argument("--weight-decay", type=float, default=0.05)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--save-every", type=int, default=200)
    ap.add_argument("--patch", type=int, default=8)
    ap.add_argument("--vit-dim", type=int, default=64)
    ap.add_argument("--vit-depth", type=int, default=4)
    ap.add_argument("--d", type=int, default=64)
    ap.add_argument("--max-minutes", type=float, default=0,
                    help="stop (and save) after this wall time; the schedule still spans --steps")
    ap.add_argument("--t-rotation-deg", type=float, default=180.0,
                    help="largest rotation of the random NeMO transform T (180: uniform over SO(3))")
    ap.add_argument("--t-scale", type=float, default=0.25, help="T's scale is U(1 - x, 1 + x)")
    ap.add_argument("--t-translation", type=float, default=0.1, help="T's translation is U(-x, x)^3")
    ap.add_argument("--objects", type=int, default=0, help="diagnosis: train on the first N objects only")
    ap.add_argument("--fixed-anchor", action="store_true", help="diagnosis: view 0 is always the anchor")
    ap.add_argument("--no-augment", action="store_true", help="diagnosis: no augmentations")
    ap.add_argument("--backbone", help="a backbone state dict from pretrain_backbone.py, loaded and frozen "
                    "(as the paper freezes its pretrained DINOv2)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    data = Sampler(a.data, (a.t_rotation_deg, a.t_scale, a.t_translation), a.objects, a.fixed_anchor,
                   not a.no_augment)
    model = init_model(small_arch(data.S, a.patch, a.vit_dim, a.vit_depth, a.d), a.seed)
    if a.backbone:
        freeze_backbone(model, torch.load(a.backbone))
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=a.lr,
                            weight_decay=a.weight_decay)
    rows, start = [], 0
    ckpt = os.path.join(a.out, "checkpoint.pt")
    if a.resume and os.path.exists(ckpt):
        c = torch.load(ckpt)
        model.load_state_dict(c["model"])
        opt.load_state_dict(c["opt"])
        rows, start = c["rows"], c["step"]
    nparam = sum(p.numel() for p in model.parameters())
    print(f"model {nparam / 1e6:.2f} M parameters, S={data.S}, {data.objects} objects; "
          f"steps {a.steps}, batch {a.batch}, points {a.points}", flush=True)
    acc, t0 = {}, time.time()
    for step in range(start, a.steps):
        rng = np.random.default_rng(np.random.SeedSequence([a.seed, step]))  # per step: resumable
        batch = [data.sample(rng, a.points) for _ in range(a.batch)]
        for g in opt.param_groups:
            g["lr"] = lr_at(step, a.steps, a.lr, a.warmup)
        model.train()
        L = step_losses(model, batch)
        opt.zero_grad()
        L["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        for k, v in L.items():
            acc.setdefault(k, []).append(float(v))
        if (step + 1) % a.log_every == 0 or step + 1 == a.steps:
            row = {"step": step + 1, "lr": lr_at(step, a.steps, a.lr, a.warmup),
                   "seconds": time.time() - t0, **{k: float(np.mean(v)) for k, v in acc.items()}}
            rows.append(row)
            acc = {}
            print(" ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)
        out_of_time = a.max_minutes > 0 and time.time() - t0 > 60 * a.max_minutes
        if out_of_time and (step + 1) % a.log_every:
            rows.append({"step": step + 1, "lr": lr_at(step, a.steps, a.lr, a.warmup),
                         "seconds": time.time() - t0, **{k: float(np.mean(v)) for k, v in acc.items()}})
        if (step + 1) % a.save_every == 0 or step + 1 == a.steps or out_of_time:
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "rows": rows, "step": step + 1}, ckpt)
            save_weights(model, os.path.join(a.out, "model.safetensors"))
            with open(os.path.join(a.out, "loss.csv"), "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
            plot(rows, os.path.join(a.out, "loss.png"))
            with open(os.path.join(a.out, "train_args.json"), "w") as f:
                json.dump(vars(a), f, indent=1)
        if out_of_time:
            print(f"stopped at step {step + 1}: --max-minutes {a.max_minutes}")
            break
    print(f"done: {a.out}/model.safetensors, loss.png ({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
