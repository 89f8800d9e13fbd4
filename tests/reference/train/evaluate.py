#!/usr/bin/python3
"""Evaluates trained weights on held-out objects with the C++ engine end to end.

  evaluate.py --weights model.safetensors --data heldout.npz --nemo-bin build/nemo --out DIR

Per held-out object (dataset.py --split heldout: shapes and textures never seen in
training): views 0..4 are the templates (view 0 the anchor), the other views the queries.
`nemo encode` builds the NeMO from the templates, `nemo decode` decodes templates and
queries in one call, `nemo pose --outputs ... --row K` runs PnP on each decoded crop
(the crop is the whole image: box 0,0,S,S, the view's intrinsics).
Metrics: amodal (and modal) mask IoU of every query crop that shows the object (engine's
mask_full / mask > 0.5 against ground truth); pose: the NeMO frame is aligned to the
object frame on the templates' poses (paper Algorithm 1, same model and choices as
geometry/align.hpp, written here in numpy/torch), then rotation (degrees) and translation
errors (object units; every object's bounding radius is about 1) of the queries' poses.
Failed poses (not ok) are counted, and left out of the medians. Also checks the engine
against the PyTorch reference on object 0 (the engine's NeMO and decoder outputs vs
nemo_ref.Model with the same weights, sample points and images: max abs differences).
Detection (when the data has dataset.py --scenes): `nemo detect --intrinsics` on each
full scene of the object; recall = scenes whose target's amodal box is matched by a
detection with box IoU >= 0.5, precision = matched / all detections; rotation error of the
matched detections' poses after the same alignment.
Writes DIR/metrics.json. --device (cpu, cuda, cuda:N, auto) places the reference side of
that check; the engine itself is the C++ binary.

reference_heldout() gives the same crop metrics without the engine (one_shot.py on the GPU
machine, where no engine is built): the PyTorch reference encodes and decodes, and
reference_pose() is the engine's PnP (geometry/pose.cpp) through OpenCV's Python binding.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import time

import cv2
import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "..", "weights"))
sys.path.insert(0, os.path.join(HERE, ".."))
import nemo_ref as R  # noqa: E402
import safetensors_io as st  # noqa: E402

sys.path.insert(0, HERE)
import runtime as rt  # noqa: E402

TEMPLATES = 5


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()}")
    return r.stdout


def rot_angle(Ra, Rb):
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def axis_angle(r):
    """Rodrigues, differentiable at r = 0 (torch)."""
    th = torch.sqrt((r * r).sum() + 1e-24)
    k = r / th
    Kx = torch.zeros(3, 3, dtype=r.dtype)
    Kx[0, 1], Kx[0, 2], Kx[1, 0], Kx[1, 2], Kx[2, 0], Kx[2, 1] = -k[2], k[1], k[2], -k[0], -k[1], k[0]
    return torch.eye(3, dtype=r.dtype) + torch.sin(th) * Kx + (1 - torch.cos(th)) * Kx @ Kx


def align(T_est, T_gt, k=5, iterations=3000, lr=1e-2, delta=1.0, tdiv=10.0):
    """Paper Algorithm 1: corrected pose [R_i R(r), s (R_i t + t_i)]; Huber(theta) +
    Huber(eps / tdiv) minimised with Adam over (log s, r, t), best parameters kept.
    k best templates and the rotation start: the proposal C_i = R_i^T G_i with the lowest
    median error over all templates (as geometry/align.hpp). Returns a function pose -> pose."""
    Rs = [T[:3, :3] for T in T_est]
    Gs = [T[:3, :3] for T in T_gt]
    errs = []
    for i in range(len(Rs)):
        C = Rs[i].T @ Gs[i]
        errs.append(np.median([rot_angle(Rs[j] @ C, Gs[j]) for j in range(len(Rs))]))
    used = list(np.argsort(errs)[:k])
    C0 = Rs[used[0]].T @ Gs[used[0]]
    r0 = cv2.Rodrigues(C0)[0][:, 0]
    te = torch.tensor(np.stack([T_est[i] for i in used]), dtype=torch.float64)
    tg = torch.tensor(np.stack([T_gt[i] for i in used]), dtype=torch.float64)
    s0 = tg[:, :3, 3].norm(dim=1).mean() / te[:, :3, 3].norm(dim=1).mean().clamp(min=1e-12)
    logs = torch.tensor(float(torch.log(s0)), dtype=torch.float64, requires_grad=True)
    r = torch.tensor(r0, dtype=torch.float64, requires_grad=True)
    t = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([logs, r, t], lr=lr)
    huber = torch.nn.HuberLoss(delta=delta)
    best = (float("inf"), None)
    for _ in range(iterations):
        Rc = axis_angle(r)
        Rh = te[:, :3, :3] @ Rc
        th = torch.acos(((Rh.transpose(1, 2) @ tg[:, :3, :3]).diagonal(dim1=1, dim2=2).sum(1) - 1).div(2).clamp(-1 + 1e-7, 1 - 1e-7))
        th_hat = torch.exp(logs) * (te[:, :3, :3] @ t + te[:, :3, 3])
        eps = (th_hat - tg[:, :3, 3]).norm(dim=1)
        L = huber(th, torch.zeros_like(th)) + huber(eps / tdiv, torch.zeros_like(eps))
        if float(L) < best[0]:
            best = (float(L), (float(torch.exp(logs)), Rc.detach().numpy().copy(), t.detach().numpy().copy()))
        opt.zero_grad()
        L.backward()
        opt.step()
    s, Rc, tc = best[1]

    def apply(T):
        out = np.eye(4)
        out[:3, :3] = T[:3, :3] @ Rc
        out[:3, 3] = s * (T[:3, :3] @ tc + T[:3, 3])
        return out
    return apply


def save_png(path, rgb_u8):
    cv2.imwrite(path, cv2.cvtColor(rgb_u8, cv2.COLOR_RGB2BGR))


def iou(a, b):
    u = (a | b).sum()
    return float((a & b).sum() / u) if u else 1.0


def box_iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    u = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / u if u > 0 else 0.0


def detect_scenes(a, d, o, od, nemo, corr):
    """`nemo detect` on the object's held-out scenes (dataset.py --scenes): per scene the
    detections, whether one matches the target's amodal box (IoU >= 0.5; at most one true
    positive per scene), and the rotation error of the matched detection's pose after the
    templates' alignment `corr` (None when the templates gave no alignment)."""
    out = []
    for k in range(d["scene_rgb"].shape[1]):
        img = os.path.join(od, f"scene{k}.png")
        save_png(img, d["scene_rgb"][o, k])
        K = d["scene_K"][o, k]
        sd = os.path.join(od, f"detect{k}")
        run([a.nemo_bin, "detect", "--weights", a.weights, "--nemo", nemo, "--image", img, "--out-dir", sd,
             "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--min-area", str(a.min_area),
             "--threads", str(a.threads), "--quiet"])
        inst = json.load(open(os.path.join(sd, "detections.json")))["instances"]
        gt = d["scene_box"][o, k]
        ious = [box_iou(e["box"], gt) for e in inst]
        best = int(np.argmax(ious)) if ious and max(ious) >= 0.5 else None
        rec = {"scene": k, "detections": len(inst), "matched": best is not None,
               "best_box_iou": float(max(ious)) if ious else 0.0}
        if best is not None and corr is not None and inst[best].get("pose", {}).get("ok"):
            T = np.eye(4)
            T[:3, :3] = d["scene_R"][o, k]
            rec["rotation_error_deg"] = rot_angle(corr(np.array(inst[best]["pose"]["T"]))[:3, :3], T[:3, :3])
        out.append(rec)
    return out


def detection_metrics(scenes):
    """Recall: scenes whose target was found; precision: matched detections / detections."""
    if not scenes:
        return {}
    n_det = sum(r["detections"] for r in scenes)
    tp = sum(r["matched"] for r in scenes)
    rot = [r["rotation_error_deg"] for r in scenes if "rotation_error_deg" in r]
    return {"detection_scenes": len(scenes), "detection_recall": tp / len(scenes),
            "detection_precision": tp / n_det if n_det else None, "detections": n_det,
            "detection_rotation_error_deg_median": float(np.median(rot)) if rot else None,
            "detection_poses_evaluated": len(rot)}


def reference_pose(pts3d, conf, K, threshold, min_points=256, iterations=500, reprojection_error=6.0,
                   ransac_confidence=0.99999, min_inlier_ratio=0.3):
    """geometry::estimate_pose with `nemo pose`'s defaults for a crop that is the whole image
    (box 0,0,S,S, so the crop camera is K): solvePnPRansac (SQPNP) on the pixels with
    conf > threshold (float32 comparison). Returns (4x4 object-to-camera or None, reason)."""
    if not (np.isfinite(pts3d).all() and np.isfinite(conf).all()):
        return None, "non-finite values in the decoded maps"
    vs, us = np.nonzero(conf > np.float32(threshold))
    if len(us) < min_points:
        return None, "too few confident points"
    obj = pts3d[vs, us].astype(np.float64)
    img = np.stack([us, vs], 1).astype(np.float64)
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, np.asarray(K, np.float64), None,
                                                 iterationsCount=iterations, reprojectionError=reprojection_error,
                                                 confidence=ransac_confidence, flags=cv2.SOLVEPNP_SQPNP)
    except cv2.error:
        return None, "RANSAC failed"
    if not ok or inl is None or len(inl) == 0:
        return None, "RANSAC failed"
    if len(inl) / len(us) < min_inlier_ratio:
        return None, "inlier ratio below the minimum"
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec[:, 0]
    return (T, "") if np.isfinite(T).all() else (None, "RANSAC failed: non-finite pose")


def score_object(d, o, mask_full, mask, poses):
    """Held-out object o's crop metrics from its decoded amodal and modal mask probabilities
    [V,S,S] and per-view poses (4x4 or None): the queries' amodal and modal IoUs, their
    rotation and translation errors after the templates' alignment, how many failed or could
    not be aligned (fewer than 2 template poses), the alignment (None then) and the
    per-object record."""
    n_views = d["rgb"].shape[1]
    gt = []
    for v in range(n_views):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = d["R"][o, v], d["t"][o, v]
        gt.append(T)
    mf, mm = np.asarray(mask_full) > 0.5, np.asarray(mask) > 0.5
    r = {"amodal": [iou(mf[v], d["amodal"][o, v]) for v in range(TEMPLATES, n_views)],
         "modal": [iou(mm[v], d["modal"][o, v]) for v in range(TEMPLATES, n_views)],
         "rot": [], "trans": [], "fails": 0}
    ok_t = [v for v in range(TEMPLATES) if poses[v] is not None]
    r["corr"] = corr = align([poses[v] for v in ok_t], [gt[v] for v in ok_t]) if len(ok_t) >= 2 else None
    for v in range(TEMPLATES, n_views):
        if corr is None or poses[v] is None:
            r["fails"] += 1
            continue
        P = corr(poses[v])
        r["rot"].append(rot_angle(P[:3, :3], gt[v][:3, :3]))
        r["trans"].append(float(np.linalg.norm(P[:3, 3] - gt[v][:3, 3])))
    r["record"] = {"object": o, "amodal_iou": r["amodal"], "template_poses_ok": len(ok_t)}
    return r


def crop_metrics(scored, reasons):
    """The summary of score_object() results over the held-out objects (metrics.json's keys)."""
    cat = lambda k: [x for r in scored for x in r[k]]  # noqa: E731
    med = lambda x: float(np.median(x)) if x else None  # noqa: E731
    ious, rot = cat("amodal"), cat("rot")
    return {"objects": len(scored), "queries": len(ious),
            "amodal_iou_mean": float(np.mean(ious)), "amodal_iou_median": med(ious),
            "modal_iou_mean": float(np.mean(cat("modal"))),
            "poses_evaluated": len(rot), "poses_failed_or_unaligned": sum(r["fails"] for r in scored),
            "pose_fail_reasons (templates and queries)": reasons,
            "rotation_error_deg_median": med(rot), "translation_error_median": med(cat("trans")),
            "translation_error_unit": "object units (bounding radius ~1; camera distance 3..6)"}


def reference_heldout(model, d, device, points=1500, conf_threshold=1.2, deadline=None):
    """evaluate.py's crop metrics with the PyTorch reference in place of the engine: per
    held-out object, the NeMO of its 5 templates (`points` sample points uniform in
    [-1,1]^3, seed 0), all views decoded, reference_pose() on each (threshold 1.2: the
    engine's default for conf mode tanh,1,2), the templates' alignment, the queries' errors.
    With a `deadline` (time.time()), no object is begun that would end past it, judged by
    the last one's time (at least one is done); returns crop_metrics() of the objects done."""
    model.eval()
    q = torch.tensor(np.random.default_rng(0).uniform(-1, 1, (points, 3)), dtype=torch.float32, device=device)
    scored, reasons, last = [], {}, 0.0
    for o in range(d["rgb"].shape[0]):
        if scored and deadline is not None and time.time() + last > deadline:
            break
        t = time.time()
        x = torch.tensor(d["rgb"][o] / 255.0, dtype=torch.float32, device=device)
        enc = model.encode(x[:TEMPLATES], q)
        dec = {k: v.float().cpu().numpy() for k, v in model.decode(x, enc["features_3d_updated"]).items()
               if k in ("pts3d", "conf", "mask", "mask_full")}
        poses = []
        for v in range(x.shape[0]):
            T, why = reference_pose(dec["pts3d"][v], dec["conf"][v], d["K"][o, v], conf_threshold)
            poses.append(T)
            if T is None:
                reasons[why] = reasons.get(why, 0) + 1
        scored.append(score_object(d, o, dec["mask_full"], dec["mask"], poses))
        last = time.time() - t
    return crop_metrics(scored, reasons)


def load_reference(weights, device=torch.device("cpu")):
    """nemo_ref.Model with the weights of a weights file (the engine's format), float32, eval."""
    W, meta, _ = st.load(weights)
    model = R.Model(R.Arch.from_weights(json.loads(meta["config"]), {k: v.shape for k, v in W.items()})).eval()
    model.load_state_dict(W)
    return model.to(device)


def engine_vs_reference(weights, nemo_path, outputs_path, images, device=torch.device("cpu")):
    """Max abs difference of the engine's surface points and decoder maps from the reference,
    run on `device` in float32 (no autocast: this is a numerical check of the engine)."""
    model = load_reference(weights, device)
    nemo, _, _ = st.load(nemo_path)
    outs, _, _ = st.load(outputs_path)
    x = torch.tensor(images / 255.0, dtype=torch.float32, device=device)
    enc = model.encode(x[:TEMPLATES], nemo["sample_points"].to(device))
    dec = model.decode(x, nemo["features_3d_updated"].to(device))
    diff = {"surface_points": float((enc["surface_points"].cpu() - nemo["surface_points"]).abs().max())}
    diff.update({k: float((dec[k].cpu() - outs[k]).abs().max()) for k in ("pts3d", "conf", "mask", "mask_full")})
    return diff


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--nemo-bin", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--points", type=int, default=1500)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--pose-args", default="", help="extra `nemo pose` options, e.g. '--conf-threshold 1.1'")
    ap.add_argument("--min-area", type=int, default=256, help="`nemo detect --min-area` for the scenes")
    rt.add_device_options(ap, amp=False, workers=False)
    a = ap.parse_args()
    dev = rt.resolve_device(a.device)  # the reference side (engine_vs_reference); the alignment
    # fits 4 numbers to 5 poses in float64 and stays on the CPU, the engine runs where it runs
    d = np.load(a.data)
    n_obj, n_views, S = d["rgb"].shape[0], d["rgb"].shape[1], d["rgb"].shape[2]
    common = ["--threads", str(a.threads), "--quiet"]
    scored, per_obj, reasons, scenes = [], [], {}, []
    for o in range(n_obj):
        od = os.path.join(a.out, f"object{o}")
        os.makedirs(od, exist_ok=True)
        paths = []
        for v in range(n_views):
            p = os.path.join(od, f"view{v}.png")
            save_png(p, d["rgb"][o, v])
            paths.append(p)
        nemo = os.path.join(od, "object.nemo")
        run([a.nemo_bin, "encode", "--weights", a.weights, "--num-points", str(a.points), "--seed", "0",
             "--out", nemo, *paths[:TEMPLATES], *common])
        run([a.nemo_bin, "decode", "--weights", a.weights, "--nemo", nemo, "--out-dir", od, *paths, *common])
        outs = st.load(os.path.join(od, "outputs.safetensors"))[0]
        if o == 0:
            check = engine_vs_reference(a.weights, nemo, os.path.join(od, "outputs.safetensors"), d["rgb"][o], dev)
            print(f"engine vs reference (object 0), max abs difference: {check}", flush=True)
        poses = []
        for v in range(n_views):
            K = d["K"][o, v]
            js = os.path.join(od, f"pose{v}.json")
            run([a.nemo_bin, "pose", "--outputs", os.path.join(od, "outputs.safetensors"), "--row", str(v),
                 "--intrinsics", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--box", f"0,0,{S},{S}",
                 "--json", js, "--quiet", *a.pose_args.split()])
            e = json.load(open(js))["poses"][0]
            poses.append(np.array(e["T"]) if e["ok"] else None)
            if not e["ok"]:
                reason = e.get("reason", "?").split(" (")[0]
                reasons[reason] = reasons.get(reason, 0) + 1
        r = score_object(d, o, outs["mask_full"], outs["mask"], poses)
        rec = r["record"]
        if "scene_rgb" in d.files:
            rec["scenes"] = detect_scenes(a, d, o, od, nemo, r["corr"])
            scenes += rec["scenes"]
        scored.append(r)
        per_obj.append(rec)
        print(f"object {o}: amodal IoU {np.mean(r['amodal']):.3f}, template poses ok "
              f"{rec['template_poses_ok']}/{TEMPLATES}", flush=True)
    m = {**crop_metrics(scored, reasons),
         "engine_vs_reference_max_abs_diff": check,
         **detection_metrics(scenes),
         "per_object": per_obj}
    with open(os.path.join(a.out, "metrics.json"), "w") as f:
        json.dump(m, f, indent=1)
    print(json.dumps({k: v for k, v in m.items() if k != "per_object"}, indent=1))


if __name__ == "__main__":
    main()
