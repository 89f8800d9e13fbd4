"""nemo bop on a Dask cluster (nemo_cpp.distributed), one task per image: the BOP19 CSV,
X.failures.json and 2D detections of nemo bop, written when every image is done.

    dask scheduler --host HOST &  dask worker tcp://HOST:8786 --nthreads 1 &  # on each machine
    PYTHONPATH=build/python python3 examples/python/dask_bop.py --scheduler tcp://HOST:8786 \
        --dataset lmo --split test --targets lmo/test_targets_bop19.json --nemos nemos/ \
        --out nemo_lmo-test.csv --detections nemo_lmo-test_det.json -- --conf-threshold 1.2

Arguments after -- are nemo bop's own (detection and pose options). Without --scheduler it
starts a cluster of --workers processes on this machine (127.0.0.1).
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
        line = nd.evaluate_bop(client, dataset=args.dataset, split=args.split, targets=args.targets,
                               nemos=args.nemos, out=args.out, detections=args.detections,
                               icp=args.icp, weights=os.path.abspath(args.checkpoint),
                               options=args.bop_options, progress=not args.no_progress)
    if cluster is not None:
        cluster.close()
    print(line)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scheduler", help="the scheduler's address (default: a local cluster)")
    parser.add_argument("--workers", type=int, default=2, help="local cluster's worker processes")
    parser.add_argument("--checkpoint", default=BUNDLED, help="weights every worker can read")
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--split", required=True)
    parser.add_argument("--targets", required=True)
    parser.add_argument("--nemos", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--detections")
    parser.add_argument("--icp", action="store_true")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("bop_options", nargs="*", help="nemo bop's options, after --")
    main(parser.parse_args())
