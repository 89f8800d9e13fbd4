#!/usr/bin/python3
"""Trains a small NeMO with the reference model (tests/reference/nemo_ref.py) on synthetic
data (dataset.py), the way the paper trains the real one (Training, supplementary Losses,
Training Details, Data Augmentation, Initial NeMO Space); see docs/training.md.

  train.py --data train.npz --out DIR [--steps N] [--batch B] [--points M] [--seed K] ...

Writes DIR/model.safetensors (our weights format, config JSON in the metadata),
DIR/loss.csv, DIR/loss.png and DIR/checkpoint.pt (model, optimizer, step, RNG states: for
--resume, which continues exactly). --device cuda runs it on a GPU, --amp bf16 autocasts
the backbone and decoder, --workers N makes the batches in N processes (the same batches
for any N); runtime.py has these.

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
import runtime as rt  # noqa: E402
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


# ---------------------------------------------------------------- batches
def collate(samples):
    """Samples of Sampler.sample -> one batch: every tensor stacked on a leading batch
    dimension, T as T_scale [B], T_R [B,3,3], T_t [B,3]."""
    out = {k: torch.stack([s[k] for s in samples]) for k in samples[0] if k != "T"}
    out["T_scale"] = torch.tensor([s["T"][0] for s in samples], dtype=torch.float32)
    out["T_R"] = torch.stack([s["T"][1] for s in samples])
    out["T_t"] = torch.stack([s["T"][2] for s in samples])
    return out


class StepBatches(torch.utils.data.Dataset):
    """Item k = the batch of training step k: `batch` samples drawn from
    SeedSequence([seed, k]), so a batch depends on the seed and the step only (not on the
    worker that makes it, nor on a resume)."""

    def __init__(self, sampler, seed, batch, points):
        self.sampler, self.seed, self.batch, self.points = sampler, seed, batch, points

    def __len__(self):
        return 2**62

    def __getitem__(self, step):
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(step)]))
        return collate([self.sampler.sample(rng, self.points) for _ in range(self.batch)])


# ---------------------------------------------------------------- model and losses
def cross_view_batch(enc, f):
    """CrossViewEncoder.forward for a batch of objects: f [B,t,g*g,d] -> [B,t*g*g,d]
    (the reference's layers are batch-first; it runs one object at a time)."""
    B, t, gg, d = f.shape
    A, O = f[:, 0], f[:, 1:].reshape(B, (t - 1) * gg, d)
    for cross, sa in zip(enc.transformers_cross, enc.transformers_self):
        if t > 1:
            O = cross(O, A)
        X = sa(torch.cat([A, O], dim=1))
        A, O = X[:, :gg], X[:, gg:]
    return torch.cat([A, O], dim=1)


def encode_train_batch(model, templates, q, amp="off"):
    """NeMOs of a batch of objects with gradients: templates [B,t,S,S,3], sample points
    q [B,n,3] -> (surface_points [B,n,3], features_3d [B,n,d]).

    With amp='bf16' only the backbone runs under autocast. The cross-view encoder, the
    lifting, the UDF, its gradient with respect to q and that gradient's backward (the
    double backward of L_chi) stay float32: the surface point is q - UDF(q) * grad/|grad|,
    so L_chi is driven by the direction of a gradient and by its derivative with respect
    to the weights; in bfloat16 (8 significant bits, about 0.4 % per operation) both would
    be rounded through every lifting and UDF layer, forward and twice backward, and the
    positional encoding's sin(32 q) would lose its finest band. (A judgement, not a
    measurement; this part is small next to the backbone and the decoder.) It also uses
    the math attention kernel, since the fused CUDA kernels have no second derivative."""
    B, t = templates.shape[:2]
    dev = templates.device
    with rt.autocast(dev, amp):
        f = model.features(templates.flatten(0, 1), {})
    with rt.no_autocast(dev), rt.math_attention():
        f = f.float()
        mem = cross_view_batch(model.nemo.cross_view_encoder, f.reshape(B, t, *f.shape[1:]))
        q = q.detach().clone().requires_grad_(True)
        feats = model.nemo.lifting(model.point_encoder(q), mem)
        dist = 2.0 * (1.0 + torch.tanh(model.nemo.nudf(feats)))  # as nemo_ref.Model.udf
        (G,) = torch.autograd.grad(dist.sum(), q, create_graph=True)
        ghat = G / G.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        return q - dist * ghat, feats


def encode_train(model, templates, q, amp="off"):
    """NeMO of one object with gradients: (surface_points [n,3], features_3d [n,d])."""
    surf, feats = encode_train_batch(model, templates[None], q[None], amp)
    return surf[0], feats[0]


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


def step_losses(model, batch, amp="off"):
    """All losses of a batch (collate()'s dict, or a list of samples; dict of scalars,
    'total' included). The device is the batch's. With amp='bf16' the decoder's forward
    (backbone, transformer, DPT) runs under autocast; its raw output is cast back to float32
    and the losses are computed in float32 (exp of the confidence, dice sums)."""
    if isinstance(batch, (list, tuple)):
        batch = collate(batch)
    images, pts = batch["images"], batch["points"]
    B, V = images.shape[:2]
    dev = images.device
    surf, feats = encode_train_batch(model, images[:, :TEMPLATES], pts, amp)
    near = torch.cdist(pts, batch["surface"]).argmin(dim=-1)
    gt_surf = torch.gather(batch["surface"], 1, near[..., None].expand(-1, -1, 3))
    chi = surface_loss(surf, gt_surf)
    moved = batch["T_scale"][:, None, None] * surf @ batch["T_R"].transpose(1, 2) + batch["T_t"][:, None]
    upd = feats + model.point_encoder(moved)
    upd = upd[:, None].expand(B, V, *upd.shape[1:]).reshape(B * V, *upd.shape[1:])
    gt = {k: batch[k].flatten(0, 1) for k in ("modal", "amodal", "pointmap")}
    with rt.autocast(dev, amp):
        dec = R.Model.decode.__wrapped__(model, images.flatten(0, 1), upd)
    raw = dec["dpt.raw"]
    if raw.dtype != torch.float32:
        raw = raw.float()
        pts3d = R.postprocess(raw.permute(0, 3, 1, 2), model.arch.depth_mode, model.arch.conf_mode)["pts3d"]
    else:
        pts3d = dec["pts3d"]
    l2d3d, cert, unc = dense_losses(raw, pts3d, gt)
    L = {"chi": chi, "2d3d": l2d3d, "certain": cert, "uncertain": unc,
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


def lr_at(step, steps, lr, warmup, time_fraction=0.0):
    """Linear warm-up, then cosine decay to 1 % of the peak. The decay's progress is the
    step's share of the steps after the warm-up, or time_fraction (elapsed / allowed wall
    time, for --time-schedule) where that is further."""
    if step < warmup:
        return lr * (step + 1) / warmup
    x = min(1.0, max((step - warmup) / max(1, steps - warmup), time_fraction))
    return lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * x)))


def time_fraction(a, t0):
    """Elapsed share of --max-minutes under --time-schedule, else 0 (the step schedule)."""
    return (time.time() - t0) / (60 * a.max_minutes) if a.time_schedule else 0.0


def add_time_options(ap, minutes_help):
    """--max-minutes and --time-schedule (train.py and pretrain_backbone.py)."""
    ap.add_argument("--max-minutes", type=float, default=0,
                    help=minutes_help + "; no step is begun that would end past it, judged by the last step")
    ap.add_argument("--time-schedule", action="store_true",
                    help="with --max-minutes: the cosine decay ends at --steps or at --max-minutes, "
                    "whichever comes first (for a run with a wall-clock budget, one_shot.py; the learning "
                    "rate then depends on the speed, so the run is not reproducible step for step)")


def past_time(a, t0, t_step):
    """--max-minutes reached, or the next step (taking as long as the last one, which began
    at t_step) would end past it."""
    now = time.time()
    return a.max_minutes > 0 and 2 * now - t_step - t0 > 60 * a.max_minutes


def check_time_options(a):
    if a.time_schedule and a.max_minutes <= 0:
        rt.fail("--time-schedule needs --max-minutes")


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


def write_outputs(a, model, rows):
    save_weights(model, os.path.join(a.out, "model.safetensors"))
    if rows:
        with open(os.path.join(a.out, "loss.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        if not a.no_plot:
            plot(rows, os.path.join(a.out, "loss.png"))
    with open(os.path.join(a.out, "train_args.json"), "w") as f:
        json.dump(vars(a), f, indent=1)


def parse_args(argv=None):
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
    add_time_options(ap, "stop (and save) after this wall time; the schedule still spans --steps "
                     "(unless --time-schedule)")
    ap.add_argument("--stop-after", type=int, default=0,
                    help="stop (and save) after this step; the schedule still spans --steps (for short "
                    "sessions: continue with --resume)")
    ap.add_argument("--t-rotation-deg", type=float, default=180.0,
                    help="largest rotation of the random NeMO transform T (180: uniform over SO(3))")
    ap.add_argument("--t-scale", type=float, default=0.25, help="T's scale is U(1 - x, 1 + x)")
    ap.add_argument("--t-translation", type=float, default=0.1, help="T's translation is U(-x, x)^3")
    ap.add_argument("--objects", type=int, default=0, help="diagnosis: train on the first N objects only")
    ap.add_argument("--fixed-anchor", action="store_true", help="diagnosis: view 0 is always the anchor")
    ap.add_argument("--no-augment", action="store_true", help="diagnosis: no augmentations")
    ap.add_argument("--backbone", help="a backbone state dict from pretrain_backbone.py, loaded and frozen "
                    "(as the paper freezes its pretrained DINOv2)")
    rt.add_device_options(ap)
    ap.add_argument("--resume", nargs="?", const="", metavar="CKPT",
                    help="continue exactly from CKPT (without a value: OUT/checkpoint.pt if it exists); "
                    "the other options must be those of the run that wrote it")
    ap.add_argument("--checkpoint-without-optimizer", action="store_true",
                    help="write OUT/checkpoint.pt without the optimizer state (a third of the size; "
                    "resuming from it restarts AdamW's moments, so it does not continue exactly)")
    ap.add_argument("--no-plot", action="store_true", help="no loss.png")
    a = ap.parse_args(argv)
    if a.workers < 0:
        rt.fail("--workers must be >= 0")
    check_time_options(a)
    return a


# Options that must agree between a checkpoint and the run that resumes it (the data of a
# step and the schedule depend on them); the others (device, workers, logging, time) may differ.
RESUME_KEYS = ("steps", "batch", "points", "lr", "weight_decay", "warmup", "seed", "patch",
               "vit_dim", "vit_depth", "d", "t_rotation_deg", "t_scale", "t_translation", "objects",
               "fixed_anchor", "no_augment", "amp", "time_schedule")


def main(argv=None):
    a = parse_args(argv)
    dev = rt.resolve_device(a.device)
    if a.amp == "bf16" and a.d != a.vit_dim and dev.type == "cpu" and torch.__version__ < "2":
        rt.fail("--amp bf16 on the CPU with torch < 2 needs --d equal to --vit-dim (its CPU autocast "
                "has no bfloat16 LayerNorm for the backbone_out convolutions' output); CUDA has")
    torch.set_num_threads(a.threads)
    os.makedirs(a.out, exist_ok=True)
    data = Sampler(a.data, (a.t_rotation_deg, a.t_scale, a.t_translation), a.objects, a.fixed_anchor,
                   not a.no_augment)
    model = init_model(small_arch(data.S, a.patch, a.vit_dim, a.vit_depth, a.d), a.seed)
    if a.backbone:
        freeze_backbone(model, torch.load(a.backbone, map_location="cpu"))
    model.to(dev)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=a.lr,
                            weight_decay=a.weight_decay)
    rows, acc, start = [], {}, 0
    ckpt = os.path.join(a.out, "checkpoint.pt")
    if a.resume is not None and (a.resume or os.path.exists(ckpt)):
        src = a.resume or ckpt
        c = rt.load_checkpoint(src, dev)
        old = c.get("args", {})
        differ = [k for k in RESUME_KEYS if k in old and old[k] != getattr(a, k)]
        if differ:
            rt.fail(f"--resume {src}: options differ from the run that wrote it: "
                    + ", ".join(f"--{k.replace('_', '-')} {old[k]} (now {getattr(a, k)})" for k in differ))
        model.load_state_dict(c["model"])
        if "opt" in c:
            opt.load_state_dict(c["opt"])
        else:
            print(f"{src} has no optimizer state: AdamW restarts (not an exact continuation)", flush=True)
        if "rng" in c:
            rt.set_rng_states(c["rng"])
        rows, acc, start = c.get("rows", []), c.get("acc", {}), c["step"]
        print(f"resumed from {src} at step {start}", flush=True)
    nparam = sum(p.numel() for p in model.parameters())
    print(f"model {nparam / 1e6:.2f} M parameters, S={data.S}, {data.objects} objects; "
          f"steps {a.steps}, batch {a.batch}, points {a.points}; device {dev}, amp {a.amp}, "
          f"workers {a.workers}", flush=True)
    t0 = time.time()
    batches = rt.loader(StepBatches(data, a.seed, a.batch, a.points), start, a.steps, a.workers, dev)
    step, done = start, start
    for step, batch in zip(range(start, a.steps), batches):
        t_step = time.time()
        batch = rt.to_device(batch, dev)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, a.steps, a.lr, a.warmup, time_fraction(a, t0))
        model.train()
        L = step_losses(model, batch, a.amp)
        opt.zero_grad()
        L["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        for k, v in L.items():
            acc.setdefault(k, []).append(float(v))
        done = step + 1
        if done % a.log_every == 0 or done == a.steps:
            row = {"step": done, "lr": opt.param_groups[0]["lr"],
                   "seconds": time.time() - t0, **{k: float(np.mean(v)) for k, v in acc.items()}}
            rows.append(row)
            acc = {}
            print(" ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)
        out_of_time = past_time(a, t0, t_step) or 0 < a.stop_after <= done
        if out_of_time and done % a.log_every:
            rows.append({"step": done, "lr": opt.param_groups[0]["lr"],
                         "seconds": time.time() - t0, **{k: float(np.mean(v)) for k, v in acc.items()}})
            acc = {}
        if done % a.save_every == 0 or done == a.steps or out_of_time:
            rt.save_checkpoint(ckpt, model.state_dict(), opt, done, not a.checkpoint_without_optimizer,
                               rows=rows, acc=acc, args=vars(a), config=model.arch.config())
            write_outputs(a, model, rows)
        if out_of_time:
            print(f"stopped at step {done} (--max-minutes {a.max_minutes}, --stop-after {a.stop_after})")
            break
    dt = time.time() - t0
    rate = (done - start) / dt if dt > 0 else 0.0
    print(f"done: {a.out}/model.safetensors, loss.png ({dt:.0f} s, {rate:.2f} steps/s on {dev})")
    return {"model": model, "steps": done, "seconds": dt, "steps_per_s": rate, "rows": rows}


if __name__ == "__main__":
    main()
