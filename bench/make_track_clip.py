#!/usr/bin/python3
"""A 30 fps 640 x 480 test clip for `nemo track --realtime` (issue 31's figures).

  bench/make_track_clip.py OUT.mp4 [--seconds 10]

The demo scene (weights/default/demo/scene.png) scaled to 480 x 480 drifts right by one
pixel per frame on grey for the first 80 % of the clip; the last 20 % is grey alone (no
object). Its box is 238,228,421,411 at frame 0 (scene.json's box x3, shifted 40 px); pass
--box 238,228,421,411 --intrinsics 468.6,468.6,280,240 (the scene's camera x3 at frame 0). Needs
python3-opencv.
"""
import argparse
import os

import cv2
import numpy as np

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--seconds", type=float, default=10)
    args = ap.parse_args()
    scene = cv2.resize(cv2.imread(os.path.join(ROOT, "weights/default/demo/scene.png")), (480, 480))
    frames = int(30 * args.seconds)
    w = cv2.VideoWriter(args.out, cv2.VideoWriter_fourcc(*"mp4v"), 30, (640, 480))
    for i in range(frames):
        f = np.full((480, 640, 3), 128, np.uint8)
        if i < int(0.8 * frames):
            x = 40 + i % 120
            f[:, x:x + 480] = scene[:, :640 - x][:, :480]
        w.write(f)
    w.release()
    print(f"{args.out}: {frames} frames, the object absent from frame {int(0.8 * frames)}")


if __name__ == "__main__":
    main()
