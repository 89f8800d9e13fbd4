"""A NeMO for every object of a folder, on a Dask cluster (nemo_cpp.distributed): OBJECTS/NAME/
holds NAME's template images, OUT/NAME.nemo is nemo encode's NeMO of them. Rerun it after a
stop and it encodes only what is missing.

    dask scheduler --host HOST &  dask worker tcp://HOST:8786 --nthreads 1 &  # on each machine
    PYTHONPATH=build/python python3 examples/python/dask_catalogue.py \
        --scheduler tcp://HOST:8786 --objects objects/ --out nemos/ --num-points 1500

Without --scheduler it starts a cluster of --workers processes on this machine (127.0.0.1).
"""
import argparse
import os

from dask.distributed import Client

from nemo_cpp import distributed as nd

HERE = os.path.dirname(os.path.abspath(__file__))
BUNDLED = os.path.join(HERE, "..", "..", "weights", "default", "model.safetensors")


def main(args):
    cluster = None if args.scheduler else nd.local_cluster(args.workers)
    with Client(args.scheduler or cluster) as client:
        summary = nd.encode_catalogue(
            client, args.objects, args.out, weights=os.path.abspath(args.checkpoint),
            options=["--num-points", str(args.num_points), "--seed", str(args.seed)],
            progress=not args.no_progress)
    if cluster is not None:
        cluster.close()
    print(f"{summary}; NeMOs in {args.out}")
    for name, reason in summary.failed.items():
        print(f"  {name}: {reason}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scheduler", help="the scheduler's address (default: a local cluster)")
    parser.add_argument("--workers", type=int, default=2, help="local cluster's worker processes")
    parser.add_argument("--checkpoint", default=BUNDLED, help="weights every worker can read")
    parser.add_argument("--objects", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--num-points", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    main(parser.parse_args())
