"""An official-style script, written against the official package: the calls of DLR-RM/NeMO's
other examples -- encoding with a point-cloud picture (run_encoder.py), decoding a video
with the prediction mosaic and PnP poses drawn (run_decoder_on_video.py,
run_pnp_on_camera_feed.py; a video file for the camera), several NeMOs at once
(run_multi_*), detection by sliding windows through the callable model
(run_detection_on_video.py), surface reconstruction with camera frustums and its HTML page
(run_*surface_reconstruction.py), the demo's intrinsics -- in a logic of our own. It runs on
nemo_cpp with `nemolib` replaced by `nemo_cpp` in its imports (test_official_scripts.py).

  official_style_tour.py --checkpoint C.pth --image-glob 'T*.png' --video V.mp4 --out-dir D --size S
"""
import argparse
import glob
import os
from functools import partial

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from einops import rearrange
from nemolib.model import Model
from nemolib.utils import (batch_transform_points, center_crop, get_3d_bbox, image_to_tensor, load_images,
                           load_nemo, masks_to_bounding_boxes, rodrigues_rotation, save_nemo, scale_images)
from nemolib.visualization import (draw_3d_box, draw_pose_axes, get_point_cloud_image,
                                   get_prediction_image_from_decoder_output, save_point_cloud_html)


def fake_camera(S, n):
    """The examples' camera (focal 1000, centre in the middle) for n crops, [1, n, 3, 3],
    and the box of the whole crop, [n, 1, 4]."""
    K = torch.tensor([[1000, 0, S / 2], [0, 1000, S / 2], [0, 0, 1]])
    return K.unsqueeze(0).repeat(n, 1, 1)[None].cpu().numpy(), torch.tensor([[0, 0, S, S]]).repeat(n, 1)[:, None, :]


def encode(model, args, device):
    images = load_images(sorted(glob.glob(args.image_glob)), size=args.size, device=device, normalize=False)
    images = rearrange(images, "t c h w -> 1 t c h w")
    sample_points = torch.rand(1, args.num_points, 3, device=device) * 2 - 1
    with torch.no_grad():
        nemo = model.encode_images(images, sample_points)
    picture = get_point_cloud_image(nemo["surface_points"].cpu().numpy(), height=96, axis_size=0.7,
                                    marker_size=3, camera_up=dict(x=0, y=1, z=0),
                                    camera_eye=dict(x=-0.8, y=-0.8, z=-0.8))[0]
    cv2.imwrite(os.path.join(args.out_dir, "NeMO.png"), picture)
    nemo["features_3d_updated"] = nemo["features_3d"] + model.point_encoder(nemo["surface_points"])
    nemo["scale_factor"] = None
    save_nemo(nemo, os.path.join(args.out_dir, "NeMO.pt"))
    return images


def decode_video(model, nemo, args, device):
    pnp = partial(model.forward, "pnp_pose_estimation", conf_threshold=args.conf_threshold,
                  reprojectionError=args.reprojection_error, confidence=0.99999, iterationsCount=500)
    K, box = fake_camera(args.size, 1)
    cap = cv2.VideoCapture(args.video)
    writer, frames, posed = None, 0, 0
    while True:
        ok, frame_bgr = cap.read()
        if not ok:
            break
        frame_rgb = center_crop(cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB))
        img = rearrange(image_to_tensor(frame_rgb, size=args.size, device=device), "t c h w -> 1 t c h w")
        with torch.no_grad():
            out = model.decode_images(img, nemo["features_3d_updated"])
        vis = cv2.cvtColor(get_prediction_image_from_decoder_output(img, out)[0], cv2.COLOR_RGB2BGR)
        for pose in pnp(out, box, K, nemo_scale_factor=1.0):
            if pose is not None:
                posed += 1
                vis = draw_3d_box(draw_pose_axes(vis, pose, K[0, 0]), pose, K[0, 0], scale=1.0)
        if writer is None:
            writer = cv2.VideoWriter(os.path.join(args.out_dir, "video_predictions.mp4"),
                                     cv2.VideoWriter_fourcc(*"mp4v"), 5, vis.shape[1::-1])
        writer.write(vis)
        frames += 1
    writer.release()
    np.savez(os.path.join(args.out_dir, "last_frame.npz"), **{k: v.numpy() for k, v in out.items()})
    print(f"video: {frames} frames, {posed} poses")
    return img


def several(model, img, args, device):
    paths = [os.path.join(args.out_dir, "NeMO.pt")] * 2
    features = torch.stack([load_nemo(p, device=device)["features_3d_updated"].squeeze(0) for p in paths])
    batch = img.repeat(features.shape[0], 1, 1, 1, 1)
    with torch.no_grad():
        out = model.decode_images(batch, features)
    mosaic = cv2.vconcat([cv2.cvtColor(v, cv2.COLOR_RGB2BGR) for v in get_prediction_image_from_decoder_output(batch, out)])
    K, box = fake_camera(args.size, features.shape[0])
    poses = model.forward("pnp_pose_estimation", out, box, K, conf_threshold=args.conf_threshold,
                          reprojectionError=args.reprojection_error, iterationsCount=500)
    print(f"several: mosaic {mosaic.shape[0]}x{mosaic.shape[1]}, {len(poses)} poses")


def detect(model, nemo, args, device):
    """Windows of half the frame's shorter side, stride half a window, decoded in one call;
    the masks averaged back into the frame, its components as boxes."""
    frame = cv2.cvtColor(cv2.VideoCapture(args.video).read()[1], cv2.COLOR_BGR2RGB)
    image = torch.from_numpy(rearrange(frame, "h w c -> c h w")).float().to(device) / 255.0
    _, H, W = image.shape
    win = min(H, W) // 2
    stride = win // 2
    pad_h, pad_w = (-(H - win)) % stride, (-(W - win)) % stride
    padded = F.pad(image, (0, pad_w, 0, pad_h))[None]
    windows = F.unfold(padded, kernel_size=win, stride=stride)  # [1, 3 win win, n]
    n = windows.shape[-1]
    patches = windows.transpose(1, 2).reshape(1, n, 3, win, win)
    with torch.no_grad():
        maps = model("xyz", images=patches, features_3d=nemo["features_3d_updated"])
    masks = scale_images(maps["mask_full"], win, win, mode="nearest", align_corners=None)
    size = padded.shape[-2:]
    summed = F.fold(masks.reshape(1, n, win * win).transpose(1, 2), size, kernel_size=win, stride=stride)
    counts = F.fold(torch.ones(1, win * win, n), size, kernel_size=win, stride=stride)
    conf = (summed / counts)[:, :, :H, :W]
    boxes, scores, _ = masks_to_bounding_boxes(conf > 0.5, conf, minimum_area=16)
    print(f"detect: {n} windows, {len(boxes[0])} boxes")


def reconstruct(model, nemo, images, args, device):
    with torch.no_grad():
        out = model.decode_images(images, nemo["features_3d_updated"])
    keep = out["conf"][0] > args.conf_threshold
    points = out["pts3d"][0].clone()[keep][None, ...]
    box = get_3d_bbox(points[0])
    centre, extent = (box[:3] + box[3:]) / 2, (box[3:] - box[:3]).max()
    points[0] = (points[0] - centre) / extent
    colors = rearrange(images[0], "bt c h w -> bt h w c")[keep][None, ...]
    K, boxes = fake_camera(args.size, images.shape[1])
    poses = model.forward("pnp_pose_estimation", out, boxes, K, conf_threshold=args.conf_threshold,
                          iterationsCount=1000, reprojectionError=args.reprojection_error)
    found = [torch.from_numpy(p).float() for p in poses if p is not None]
    cameras = torch.stack([torch.linalg.inv(p) for p in found]) if found else None
    axis = torch.tensor([[0.0, 1.0, 0.0]])
    for step in range(2):
        T = torch.eye(4).repeat(1, 1, 1)
        T[..., :3, :3] = rodrigues_rotation(axis, torch.tensor([step * np.pi / 4]))
        turned = batch_transform_points(points.clone(), T)
        picture = get_point_cloud_image(turned.cpu().numpy(), color=colors.cpu().numpy(), height=96, width=96,
                                        axis_size=1.0, camera_up=dict(x=0, y=-1, z=0),
                                        camera_poses=None if cameras is None else torch.bmm(T.expand(len(cameras), -1, -1), cameras),
                                        camera_colors=[(0.0, 0.447, 0.741)] * len(found))[0]
        cv2.imwrite(os.path.join(args.out_dir, f"turn_{step}.png"), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    save_point_cloud_html(points.cpu().numpy(), color=colors.cpu().numpy(), camera_poses=cameras, downsample=200,
                          html_file=os.path.join(args.out_dir, "reconstruction.html"))
    # nemo_demo.py's live step: intrinsics of every template, [1, t, 3, 3], for one frame.
    one = {k: v[:, :1] for k, v in out.items()}
    demo = model.forward("pnp_pose_estimation", one, boxes[:1], K[:1], conf_threshold=args.conf_threshold,
                         iterationsCount=1000, reprojectionError=args.reprojection_error)
    print(f"reconstruct: {points.shape[1]} points, {len(found)} of {images.shape[1]} cameras, demo {len(demo)}")


def main(args):
    device = torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(args.seed)
    os.makedirs(args.out_dir, exist_ok=True)
    model = Model.from_checkpoint(args.checkpoint, device=device)
    model.eval()
    images = encode(model, args, device)
    nemo = load_nemo(os.path.join(args.out_dir, "NeMO.pt"), device=device)
    img = decode_video(model, nemo, args, device)
    several(model, img, args, device)
    detect(model, nemo, args, device)
    reconstruct(model, nemo, images, args, device)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--checkpoint", default="checkpoints/checkpoint.pth")
    parser.add_argument("--image-glob", default="assets/mug/*.jpg")
    parser.add_argument("--video", default="assets/mug/video.mp4")
    parser.add_argument("--out-dir", default="out/mug")
    parser.add_argument("--size", default=224, type=int)
    parser.add_argument("--num-points", default=1500, type=int)
    parser.add_argument("--seed", default=0, type=int)
    parser.add_argument("--conf-threshold", default=1.2, type=float)
    parser.add_argument("--reprojection-error", default=2.0, type=float)
    main(parser.parse_args())
