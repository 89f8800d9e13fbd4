"""One image against several NeMOs at once (the official run_multi_decoder_on_camera_feed.py
logic, on nemo_cpp): each NeMO is a batch row, the image repeated per row.

    PYTHONPATH=build/python python3 examples/python/several_nemos.py \
        --nemo-paths out/a.nemo out/b.nemo --image-path weights/default/demo/scene.png
"""
import argparse
import os

import numpy as np

import nemo_cpp

HERE = os.path.dirname(os.path.abspath(__file__))
BUNDLED = os.path.join(HERE, "..", "..", "weights", "default", "model.safetensors")


def main(args):
    model = nemo_cpp.Model.from_checkpoint(args.checkpoint)
    nemos = [nemo_cpp.load_nemo(p) for p in args.nemo_paths]
    counts = {n["features_3d_updated"].shape[1] for n in nemos}
    if len(counts) != 1:
        raise SystemExit(f"the NeMOs have different point counts {sorted(counts)}: decode them one by one")
    features = np.concatenate([n["features_3d_updated"] for n in nemos])  # [b, n, d]
    image = nemo_cpp.load_image(args.image_path, model.image_size)[None]  # [1, 1, 3, S, S]
    images = np.repeat(image, len(nemos), axis=0)      # [b, 1, 3, H, W]
    decoder_output = model.decode_images(images, features)
    for path, mask, conf in zip(args.nemo_paths, decoder_output["mask"], decoder_output["conf"]):
        visible = mask[0] > 0.5
        mean_conf = float(conf[0][visible].mean()) if visible.any() else float("nan")
        print(f"{os.path.basename(path)}: mask {visible.mean():.1%} of the crop, mean conf {mean_conf:.3f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=BUNDLED)
    parser.add_argument("--nemo-paths", nargs="+", required=True)
    parser.add_argument("--image-path", required=True)
    main(parser.parse_args())
