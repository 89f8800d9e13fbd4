#!/usr/bin/python3
"""Regenerates this folder's photographs from Debian 12's wallpaper packages (README.md).

  make_photos.py [--root /] [--out DIR] [--side 256] [--quality 85]

Reads the originals under ROOT (/ when the packages are installed; or a folder where they
were unpacked: `apt-get download mate-backgrounds plasma-workspace-wallpapers && dpkg -x
PKG.deb ROOT`), downscales each so that its longer side is --side pixels (area
interpolation) and writes OUT/train/NAME.jpg and OUT/heldout/NAME.jpg (baseline JPEG,
--quality). The split is fixed below: no photograph is in both lists. Not run by the tests
(the packages are not installed by scripts/setup); the committed files are its output.
"""
import argparse
import os
import sys

import cv2

MATE = "usr/share/backgrounds/mate/nature/"           # mate-backgrounds 1.26.0-1, GPL-2+
PLASMA = "usr/share/wallpapers/{}/contents/images/2560x1600.jpg"  # plasma-workspace-wallpapers 4:5.27.5-2, GPL-2+

# (output name, path under ROOT, split)
PHOTOS = [(n.lower(), MATE + n + ".jpg", "train") for n in
          ("Aqua", "Blinds", "Dune", "FreshFlower", "Garden", "GreenMeadow", "RainDrops", "TwoWings", "Wood")] + \
         [(n.lower(), MATE + n + ".jpg", "heldout") for n in ("LadyBird", "Storm", "YellowFlower")] + \
         [(n.lower(), PLASMA.format(n), "train") for n in
          ("Autumn", "BytheWater", "ColdRipple", "FallenLeaf", "Grey", "OneStandsOut")] + \
         [(n.lower(), PLASMA.format(n), "heldout") for n in ("ColorfulCups", "EveningGlow", "Path")]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default="/")
    ap.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    ap.add_argument("--side", type=int, default=256)
    ap.add_argument("--quality", type=int, default=85)
    a = ap.parse_args()
    for name, path, split in PHOTOS:
        src = os.path.join(a.root, path)
        img = cv2.imread(src, cv2.IMREAD_COLOR)
        if img is None:
            sys.exit(f"make_photos.py: {src}: missing or unreadable (is its package installed or unpacked there?)")
        h, w = img.shape[:2]
        s = a.side / max(h, w)
        img = cv2.resize(img, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
        os.makedirs(os.path.join(a.out, split), exist_ok=True)
        dst = os.path.join(a.out, split, name + ".jpg")
        tmp = dst + ".tmp.jpg"
        if not cv2.imwrite(tmp, img, [cv2.IMWRITE_JPEG_QUALITY, a.quality]):
            sys.exit(f"make_photos.py: {dst}: could not write")
        os.replace(tmp, dst)
    print(f"wrote {len(PHOTOS)} photographs under {a.out}")


if __name__ == "__main__":
    main()
