"""Decode an image with a NeMO (the official examples/run_decoder_on_image.py, on nemo_cpp).

    PYTHONPATH=build/python python3 examples/python/decode_image.py --nemo-path out/obj.nemo \
        --image-path weights/default/demo/scene.png --out out/decoder_output.npz
"""
import argparse
import os

import numpy as np

import nemo_cpp

HERE = os.path.dirname(os.path.abspath(__file__))
BUNDLED = os.path.join(HERE, "..", "..", "weights", "default", "model.safetensors")


def main(args):
    model = nemo_cpp.Model.from_checkpoint(args.checkpoint)
    images = nemo_cpp.load_image(args.image_path, model.image_size)[None]  # [1, 1, 3, S, S]
    nemo = nemo_cpp.load_nemo(args.nemo_path)
    decoder_output = model.decode_images(images, nemo["features_3d_updated"])
    print("##### Decoder Output Keys:")
    for key, value in decoder_output.items():
        print(f"\t- {key} {list(value.shape)}")
    mask = decoder_output["mask"][0, 0] > 0.5
    print(f"Modal mask covers {mask.mean():.1%} of the crop")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    np.savez(args.out, **decoder_output)
    print(f"Written decoder output to `{args.out}`")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=BUNDLED)
    parser.add_argument("--nemo-path", required=True, help="a .nemo file")
    parser.add_argument("--image-path", required=True)
    parser.add_argument("--out", default="out/decoder_output.npz")
    main(parser.parse_args())
