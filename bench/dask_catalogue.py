"""The catalogue job's wall time on a LocalCluster (127.0.0.1) of 1 worker and of 2 workers x
1 thread, against a plain loop of the same in-process encodes, and Dask's cost per task
(docs/performance.md, "Dask"). Rounds alternate; medians are printed.

    PYTHONPATH=build/python /usr/bin/python3 bench/dask_catalogue.py [--objects 24] [--rounds 3]
"""
import argparse
import os
import shutil
import statistics
import tempfile
import time

from dask.distributed import Client

import nemo_cpp
from nemo_cpp import distributed as nd

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
BUNDLED = os.path.join(ROOT, "weights", "default", "model.safetensors")
TEMPLATES = [os.path.join(ROOT, "weights", "default", "demo", "templates", f"template_{i}.png")
             for i in range(5)]
OPTIONS = ["--num-points", "1500", "--seed", "0"]


def make_objects(folder, n):
    for k in range(n):
        obj = os.path.join(folder, f"obj{k:04d}")
        os.makedirs(obj)
        for i, src in enumerate(TEMPLATES):
            shutil.copy(src, os.path.join(obj, f"view_{i}.png"))


def plain_loop(objects, out):
    """The same encodes, one after the other in this process (the model loaded before)."""
    os.makedirs(out)
    start = time.perf_counter()
    for name in sorted(os.listdir(objects)):
        folder = os.path.join(objects, name)
        nemo_cpp._core.cli_encode(["--quiet", "--threads", "1", "--weights", BUNDLED, *OPTIONS,
                                   "--out", os.path.join(out, name + ".nemo")]
                                  + sorted(os.path.join(folder, f) for f in os.listdir(folder)))
    return time.perf_counter() - start


def on_cluster(client, objects, out):
    start = time.perf_counter()
    summary = nd.encode_catalogue(client, objects, out, weights=BUNDLED, options=OPTIONS, progress=False)
    assert not summary.failed and not summary.skipped, summary
    return time.perf_counter() - start


def noop_tasks(client, n):
    """Seconds per task of n tasks that do nothing (submit, schedule, run, gather)."""
    start = time.perf_counter()
    client.gather(client.map(lambda i: i, range(n), pure=False))
    return (time.perf_counter() - start) / n


def main(args):
    work = tempfile.mkdtemp(prefix="dask_catalogue.")
    objects = os.path.join(work, "objects")
    make_objects(objects, args.objects)
    clusters = {w: nd.local_cluster(w, silence_logs=40) for w in (1, 2)}
    clients = {w: Client(c) for w, c in clusters.items()}
    for w, c in clients.items():  # each worker loads the model before the timed runs
        on_cluster(c, objects, os.path.join(work, f"warm{w}"))
    plain_loop(objects, os.path.join(work, "warm_loop"))
    times = {"loop": [], 1: [], 2: []}
    for r in range(args.rounds):
        times["loop"].append(plain_loop(objects, os.path.join(work, f"loop{r}")))
        for w in (1, 2):
            times[w].append(on_cluster(clients[w], objects, os.path.join(work, f"w{w}_{r}")))
    noop = statistics.median(noop_tasks(clients[1], 200) for _ in range(args.rounds))
    med = {k: statistics.median(v) for k, v in times.items()}
    n = args.objects
    print(f"{n} objects of {len(TEMPLATES)} templates, {OPTIONS}, bundled model, {args.rounds} rounds "
          f"(medians); load average {os.getloadavg()[0]:.1f}")
    spread = {k: f"({min(v):.2f}-{max(v):.2f})" for k, v in times.items()}
    print(f"plain loop (1 thread):      {med['loop']:.2f} s {spread['loop']}, "
          f"{med['loop'] / n * 1e3:.1f} ms per object")
    print(f"1 worker x 1 thread:        {med[1]:.2f} s {spread[1]}")
    print(f"2 workers x 1 thread:       {med[2]:.2f} s {spread[2]}, 1 worker / 2 workers = "
          f"{med[1] / med[2]:.2f}")
    print(f"Dask per object vs loop:    {(med[1] - med['loop']) / n * 1e3:.1f} ms")
    print(f"Dask per no-op task:        {noop * 1e3:.2f} ms")
    for c in list(clients.values()) + list(clusters.values()):
        c.close()
    shutil.rmtree(work)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=24)
    parser.add_argument("--rounds", type=int, default=3)
    main(parser.parse_args())
