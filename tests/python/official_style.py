"""An official-style script: the logic of DLR-RM/NeMO's examples/run_encoder.py,
run_decoder_on_image.py and run_pnp_on_camera_feed.py (a frame file for the camera), their
visualisation and einops left out, written against the official package. It runs on
nemo_cpp with `nemolib` replaced by `nemo_cpp` in its imports (test_examples.py does that);
nothing else changes.

  official_style.py --checkpoint W --image-glob 'T*.png' --image-path Q.png --frame-path F.png --out-dir D
"""
import argparse
import glob
import os
from functools import partial

import cv2
import numpy as np
import torch
from nemolib.model import Model
from nemolib.utils import center_crop, image_to_tensor, load_image, load_images, load_nemo, save_nemo


def main(args):
    device = torch.device("cuda:0" if torch.cuda.is_available() else "cpu")
    os.makedirs(args.out_dir, exist_ok=True)
    model = Model.from_checkpoint(args.checkpoint, device=device)
    model.eval()

    # run_encoder.py
    images = load_images(sorted(glob.glob(args.image_glob)), device=device, normalize=False)
    images = images[None]  # rearrange(images, 't c h w -> 1 t c h w')
    sample_points = torch.rand(1, args.num_points, 3, device=device) * 2 - 1
    with torch.no_grad():
        nemo = model.encode_images(images, sample_points)
    nemo["features_3d_updated"] = nemo["features_3d"] + model.point_encoder(nemo["surface_points"])
    nemo["scale_factor"] = None
    nemo_path = os.path.join(args.out_dir, "NeMO.pt")
    save_nemo(nemo, nemo_path)

    # run_decoder_on_image.py
    images = load_image(args.image_path, device=device, normalize=False)[None]
    nemo = load_nemo(nemo_path, device=device)
    with torch.no_grad():
        decoder_output = model.decode_images(images, nemo["features_3d_updated"])
    np.savez(os.path.join(args.out_dir, "image.npz"), **{k: np.asarray(v) for k, v in decoder_output.items()})

    # run_pnp_on_camera_feed.py, one frame
    frame_bgr = cv2.imread(args.frame_path)
    frame_rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
    frame_rgb = center_crop(frame_rgb)
    img_tensor = image_to_tensor(frame_rgb, device=device, normalize=False)[None]  # [1,1,3,H,W]
    with torch.no_grad():
        decoder_output = model.decode_images(img_tensor, nemo["features_3d_updated"])
    fake_intrinsic = torch.tensor([[1000, 0, 224 / 2], [0, 1000, 224 / 2], [0, 0, 1]])
    fake_intrinsic = fake_intrinsic.unsqueeze(0).repeat(img_tensor.shape[1], 1, 1)[None, ...].cpu().numpy()
    new_bbox = torch.tensor([[0, 0, 224, 224]]).repeat(img_tensor.shape[1], 1)[:, None, :]
    pnp_func = partial(model.forward, "pnp_pose_estimation", conf_threshold=args.conf_threshold,
                       reprojectionError=2.0, confidence=0.99999, iterationsCount=500,
                       min_inlier_ratio=0.0, verbose=False)
    pose_estimations = pnp_func(decoder_output, new_bbox, fake_intrinsic, nemo_scale_factor=1.0)
    np.savez(os.path.join(args.out_dir, "frame.npz"), **{k: np.asarray(v) for k, v in decoder_output.items()})
    print("Camera Poses", len([pose for pose in pose_estimations if pose is not None]),
          "of", len(pose_estimations))


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--checkpoint", default="checkpoints/checkpoint.pth")
    parser.add_argument("--image-glob", default="assets/mug/*.jpg")
    parser.add_argument("--image-path", default="assets/query_image.jpg")
    parser.add_argument("--frame-path", required=True)
    parser.add_argument("--out-dir", default="out/mug")
    parser.add_argument("--num-points", default=1500, type=int)
    parser.add_argument("--conf-threshold", default=1.2, type=float)
    main(parser.parse_args())
