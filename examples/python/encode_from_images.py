"""Encode a NeMO from template images (the official examples/run_encoder.py, on nemo_cpp).

    PYTHONPATH=build/python python3 examples/python/encode_from_images.py \
        --image-glob 'weights/default/demo/templates/template_[0-3].png' --out out/obj.nemo
"""
import argparse
import glob
import os

import nemo_cpp

HERE = os.path.dirname(os.path.abspath(__file__))
BUNDLED = os.path.join(HERE, "..", "..", "weights", "default", "model.safetensors")


def main(args):
    image_paths = sorted(glob.glob(args.image_glob))
    if not image_paths:
        raise SystemExit(f"no image matches {args.image_glob!r}")
    print(f"Found `{len(image_paths)}` template images.")
    model = nemo_cpp.Model.from_checkpoint(args.checkpoint)
    # The official loader's pixels, [1, t, 3, S, S] in [0, 1] (the official example takes
    # load_images' default size, 224, its model's S).
    images = nemo_cpp.load_images(image_paths, model.image_size)[None]
    nemo = model.encode_images(images, args.num_points, seed=args.seed)
    # The official example's update (encode_images returns it already, the same values).
    nemo["features_3d_updated"] = nemo["features_3d"] + model.point_encoder(nemo["surface_points"])
    nemo["scale_factor"] = None
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    nemo_cpp.save_nemo(nemo, args.out)
    print(f"Saved a NeMO of {nemo['surface_points'].shape[1]} points to `{args.out}`")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=BUNDLED, help="weights (.safetensors)")
    parser.add_argument("--image-glob", required=True, help="template images, the first the anchor")
    parser.add_argument("--num-points", default=1500, type=int)
    parser.add_argument("--seed", default=0, type=int)
    parser.add_argument("--out", default="out/NeMO.nemo")
    main(parser.parse_args())
