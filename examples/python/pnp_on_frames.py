"""Poses on a sequence of frames (the official examples/run_pnp_on_camera_feed.py, on
nemo_cpp, frames from files instead of a camera): each frame's centre square, as the
official example cuts it, or a square box around the object, is resized to the model's
S x S as the official image_to_tensor does, decoded, and PnP gives the object-to-camera
pose or the reason it failed.

    PYTHONPATH=build/python python3 examples/python/pnp_on_frames.py --nemo-path out/obj.nemo \
        --frames 'weights/default/demo/scene.png' --intrinsics 156.2,156.2,80,80 --box 66,76,127,137
"""
import argparse
import glob
import os

import numpy as np

import nemo_cpp

HERE = os.path.dirname(os.path.abspath(__file__))
BUNDLED = os.path.join(HERE, "..", "..", "weights", "default", "model.safetensors")


def numbers(text, count):
    values = [float(v) for v in text.split(",")]
    if len(values) != count:
        raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers, got {text!r}")
    return values


def main(args):
    nemo = nemo_cpp.load_nemo(args.nemo_path)
    model = nemo_cpp.Model.from_checkpoint(args.checkpoint)
    fx, fy, cx, cy = args.intrinsics
    intrinsic = np.array([[[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]]])  # [b, t, 3, 3]
    frames = sorted(glob.glob(args.frames))
    if not frames:
        raise SystemExit(f"no frame matches {args.frames!r}")
    for frame_idx, path in enumerate(frames):
        if args.box:
            x0, y0, x1, _ = (int(round(v)) for v in args.box)
            side = x1 - x0
        else:  # the official example's center_crop: the centre square of the shorter side
            h, w = nemo_cpp.load_image(path, None).shape[2:]
            side = min(h, w)
            x0, y0 = (w - side) // 2, (h - side) // 2
        # [1, 1, 3, S, S]: the square cut from the frame (black outside it), resized to S x S
        # as the official image_to_tensor does; the box it was cut along, in frame pixels.
        crop = nemo_cpp.load_image(path, model.image_size, crop=(x0, y0, side))[None]
        bbox = np.array([[[x0, y0, x0 + side, y0 + side]]], np.float32)
        decoder_output = model.decode_images(crop, nemo["features_3d_updated"])
        poses = model.forward("pnp_pose_estimation", decoder_output, bbox, intrinsic,
                              conf_threshold=args.conf_threshold, reprojectionError=2.0,
                              confidence=0.99999, iterationsCount=500, min_inlier_ratio=0.0)
        if poses[0] is not None:
            print(f"frame {frame_idx}: pose\n{np.array2string(poses[0], precision=4)}")
        else:  # our failure reasons, beside the official None
            why = model.estimate_poses(decoder_output, bbox, intrinsic,
                                       conf_threshold=args.conf_threshold, reprojectionError=2.0,
                                       iterationsCount=500)[0].reason
            print(f"frame {frame_idx}: no pose ({why})")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=BUNDLED)
    parser.add_argument("--nemo-path", required=True)
    parser.add_argument("--frames", required=True, help="a glob of frame images, in order")
    parser.add_argument("--intrinsics", required=True, type=lambda t: numbers(t, 4), help="fx,fy,cx,cy")
    parser.add_argument("--box", type=lambda t: numbers(t, 4),
                        help="x0,y0,x1,y1: a square box around the object (default: the centre square)")
    parser.add_argument("--conf-threshold", default=1.2, type=float)
    main(parser.parse_args())
