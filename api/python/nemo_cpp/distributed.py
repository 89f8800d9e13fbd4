"""NeMO catalogues and BOP evaluation on a Dask cluster (dask.distributed).

    from dask.distributed import Client
    from nemo_cpp import distributed as nd
    client = Client("tcp://scheduler:8786")
    summary = nd.encode_catalogue(client, "objects/", "nemos/", weights="model.safetensors",
                                  options=["--num-points", "1500"])
    line = nd.evaluate_bop(client, dataset="lmo", split="test", targets="lmo/test_targets_bop19.json",
                           nemos="nemos/", out="results.csv", weights="model.safetensors")

The workers run nemo's own commands in their process (nemo_cpp._core.cli_encode and
BopJob, api/python/cli_jobs.cpp): each NeMO is the file `nemo encode` writes from the same
images and options, and the BOP files are `nemo bop`'s (its per-image pieces, merged by its
own writer), the per-image time column aside. Every path is read and written by the
workers, so the objects, dataset, weights and outputs must be visible to every worker
under the same path; the client needs none of them. A worker loads each weights file once
per process and runs one engine call at a time with `threads` engine threads (default:
its own thread count, `dask worker --nthreads`). local_cluster() starts a cluster on this
machine with every socket on 127.0.0.1.

nemo_cpp imports without Dask; these helpers then raise ImportError saying what to install.
"""
import ctypes
import dataclasses
import json
import os
import sys
import threading
import uuid

try:
    import distributed as _dd
except ImportError as _e:  # the helpers say so when called
    _dd, _DASK_MISSING = None, _e

from . import _core

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MESH_NAMES = ("mesh.ply", "mesh.obj")
ANCHOR_POSE = "anchor_pose.txt"
FAILURES = "catalogue.failures.json"


def _require(client):
    if _dd is None:
        raise ImportError("nemo_cpp.distributed needs Dask's distributed package (Debian: apt-get "
                          f"install python3-distributed; pip: pip install distributed): {_DASK_MISSING}")
    if client is not None and not isinstance(client, _dd.Client):
        raise TypeError(f"client must be a dask.distributed.Client, got {type(client).__name__}")
    if not hasattr(_core, "cli_encode"):
        raise ImportError("this nemo_cpp was built without nemo's commands (NEMO_BUILD_CLI=OFF)")


# ---- on the workers ---------------------------------------------------------------------

def _malloc_for_the_engine():
    """Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, which also fixes glibc's
    mmap threshold at 128 KiB: every engine buffer above it is then mapped and faulted in
    anew, and an encode took twice as long (docs/performance.md, "Dask"). A threshold of
    32 MiB (glibc's own dynamic maximum) gives the plain process's speed; the trim setting
    stays. Once per process, unless MALLOC_MMAP_THRESHOLD_ is set."""
    global _malloc_done
    if _malloc_done or "MALLOC_MMAP_THRESHOLD_" in os.environ or not sys.platform.startswith("linux"):
        return
    _malloc_done = True
    try:
        ctypes.CDLL(None).mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD (malloc.h)
    except (OSError, AttributeError):  # not glibc
        pass


_malloc_done = False

# One engine call at a time per worker process: Dask runs up to --nthreads tasks at once,
# and each already uses `threads` engine threads.
_engine = threading.Lock()


@dataclasses.dataclass(frozen=True)
class _Engine:
    """The engine options of every in-process command, resolved on the worker that runs it."""
    weights: object = None
    precision: object = None
    threads: object = None

    def args(self):
        """--quiet, the weights and the engine threads (the worker's thread count unless
        given)."""
        _malloc_for_the_engine()
        threads = self.threads
        if threads is None:
            worker = _dd.get_worker()
            threads = worker.state.nthreads if hasattr(worker, "state") else worker.nthreads
        args = ["--quiet", "--threads", str(int(threads))]
        if self.weights is not None:
            args += ["--weights", os.fspath(self.weights)]
        if self.precision is not None:
            args += ["--precision", self.precision]
        return args


def _list_objects(objects_dir, out_dir):
    """The objects (sub-folders, by name) and each one's nemo encode inputs; removes the
    temporary files a killed encode left in out_dir (the run owns that folder)."""
    os.makedirs(out_dir, exist_ok=True)
    _remove_leftovers(out_dir)
    objects = []
    for name in sorted(os.listdir(objects_dir)):
        folder = os.path.join(objects_dir, name)
        if not os.path.isdir(folder):
            continue
        files = sorted(os.listdir(folder))
        images = [os.path.join(folder, f) for f in files if f.lower().endswith(IMAGE_SUFFIXES)]
        mesh = next((os.path.join(folder, m) for m in MESH_NAMES if m in files), None)
        objects.append({"name": name, "images": images, "mesh": mesh,
                        "anchor": os.path.join(folder, ANCHOR_POSE) if ANCHOR_POSE in files else None})
    return objects


def _remove_leftovers(out_dir):
    """The NAME.nemo.tmp.PID (and failures file's) temporary files of a task killed before
    its rename."""
    for f in os.listdir(out_dir):
        if ".nemo.tmp." in f or f.startswith(FAILURES + ".tmp."):
            os.remove(os.path.join(out_dir, f))


def _encode_object(obj, out_dir, options, engine, min_templates):
    """One object -> OUT/NAME.nemo, unless a NeMO of the same weights is there already.
    Returns (name, "done" | "skipped" | "failed", reason)."""
    name, out = obj["name"], os.path.join(out_dir, obj["name"] + ".nemo")
    engine = engine.args()
    try:
        with _engine:
            identity = _core.cli_model_identity(engine)
            if os.path.exists(out):
                try:
                    current = _core.load_nemo(out)["model_fingerprint"] == identity
                except (OSError, ValueError):  # not a NeMO we can read: encode it again
                    current = False
                if current:
                    return name, "skipped", ""
            if len(obj["images"]) < min_templates:
                return name, "failed", (f"{len(obj['images'])} template image(s), at least "
                                        f"{min_templates} needed")
            args = engine + list(options)
            if obj["mesh"] is not None:
                if obj["anchor"] is None:
                    return name, "failed", f"{obj['mesh']} without {ANCHOR_POSE} (the anchor's pose)"
                with open(obj["anchor"]) as f:
                    args += ["--mesh", obj["mesh"], "--anchor-pose", f.read().strip()]
            _core.cli_encode(args + ["--out", out] + obj["images"])
        return name, "done", ""
    except Exception as e:  # the object's failure, not the run's
        return name, "failed", str(e)


def _write_failures(out_dir, results):
    """OUT/catalogue.failures.json (name and reason of each failed object), atomically,
    and no temporary file of a killed encode left behind."""
    _remove_leftovers(out_dir)
    failed = [{"name": n, "reason": r} for n, s, r in results if s == "failed"]
    path = os.path.join(out_dir, FAILURES)
    tmp = f"{path}.tmp.{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(failed, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


_jobs = {}  # nemo bop's arguments -> its BopJob (targets, NeMOs, model), per worker process
_jobs_lock = threading.Lock()


def _bop_job(args):
    key = tuple(args)
    with _jobs_lock:
        if key not in _jobs:
            _jobs.clear()  # one evaluation at a time keeps its NeMOs; the model stays cached
            _jobs[key] = _core.BopJob(list(args))
        return _jobs[key]


def _bop_images(args):
    return _bop_job(args).images


def _bop_run(args, i):
    job = _bop_job(args)
    with _engine:
        return job.run(i)


def _bop_write(args, results):
    return _bop_job(args).write(results)


# ---- on the client ----------------------------------------------------------------------

def local_cluster(n_workers=2, threads_per_worker=1, **kwargs):
    """A dask.distributed.LocalCluster of worker processes on this machine, every socket on
    127.0.0.1 (the scheduler's and workers' HTTP servers too: Dask binds those to every
    interface unless told, even with the dashboard off). kwargs go to LocalCluster."""
    _require(None)
    loopback = dict(host="127.0.0.1", dashboard_address="127.0.0.1:0",
                    worker_dashboard_address="127.0.0.1:0", processes=True)
    return _dd.LocalCluster(n_workers=n_workers, threads_per_worker=threads_per_worker,
                            **dict(loopback, **kwargs))


@dataclasses.dataclass
class CatalogueSummary:
    """What encode_catalogue did: names of the objects encoded, skipped (a NeMO of the same
    weights was there) and failed (name -> reason, also in failures_file)."""
    done: list
    skipped: list
    failed: dict
    failures_file: str

    def __str__(self):
        return (f"{len(self.done)} encoded, {len(self.skipped)} skipped (current), "
                f"{len(self.failed)} failed")


def _wait(client, futures, progress):
    if progress:
        _dd.progress(futures)
    return client.gather(futures)


def encode_catalogue(client, objects_dir, out_dir, *, weights=None, options=(), precision=None,
                     threads=None, min_templates=1, progress=True):
    """A NeMO per object of objects_dir on the cluster: OBJECTS/NAME/ holds NAME's template
    images (*.png, *.jpg, *.jpeg, the first by name the anchor), and optionally a CAD mesh
    (mesh.ply or mesh.obj) with anchor_pose.txt (nemo encode --anchor-pose's 12 numbers);
    OUT/NAME.nemo is `nemo encode [--weights W] OPTIONS [--mesh M --anchor-pose P] --out
    OUT/NAME.nemo IMAGES`, written atomically. An object whose NeMO is there and was encoded
    with the same weights is skipped, so a stopped run resumes; one that fails (an unreadable
    image, fewer than min_templates images) is recorded with its reason in
    OUT/catalogue.failures.json and the summary, and the others go on. options: nemo
    encode's own (e.g. ["--num-points", "1500", "--seed", "0"]); threads: engine threads per
    worker (default: the worker's thread count). progress: Dask's progress bar."""
    _require(client)
    objects_dir, out_dir = os.fspath(objects_dir), os.fspath(out_dir)
    objects = client.submit(_list_objects, objects_dir, out_dir, pure=False).result()
    engine, run = _Engine(weights, precision, threads), uuid.uuid4().hex
    futures = [client.submit(_encode_object, obj, out_dir, list(options), engine, min_templates,
                             key=f"nemo-encode-{obj['name']}-{run}")
               for obj in objects]
    results = _wait(client, futures, progress) if futures else []
    failures = client.submit(_write_failures, out_dir, results, pure=False).result()
    by = {s: [n for n, st, _ in results if st == s] for s in ("done", "skipped")}
    return CatalogueSummary(by["done"], by["skipped"],
                            {n: r for n, s, r in results if s == "failed"}, failures)


def evaluate_bop(client, *, dataset, split, targets, nemos, out, detections=None, icp=False,
                 weights=None, options=(), precision=None, threads=None, progress=True):
    """`nemo bop` on the cluster, one task per image: the same X.csv, X.failures.json and
    detections file (rows in the same order; the time column is each image's own run),
    written once every image is done, each atomically. A worker that dies mid-image has its
    images run again elsewhere; nothing is written until all are in. options: nemo bop's
    detection and pose options (e.g. ["--conf-threshold", "1.2"]); threads: engine threads
    per worker (default: the worker's thread count). Returns nemo bop's summary line."""
    _require(client)
    args = ["--dataset", os.fspath(dataset), "--split", split, "--targets", os.fspath(targets),
            "--nemos", os.fspath(nemos), "--out", os.fspath(out)] + list(options)
    if detections is not None:
        args += ["--detections", os.fspath(detections)]
    if icp:
        args += ["--icp"]
    engine, run = _Engine(weights, precision, threads), uuid.uuid4().hex
    images = client.submit(_bop_step, _bop_images, engine, args, pure=False).result()
    futures = [client.submit(_bop_step, _bop_run, engine, args, i, key=f"nemo-bop-{scene}-{im}-{run}")
               for i, (scene, im) in enumerate(images)]
    results = _wait(client, futures, progress)
    return client.submit(_bop_step, _bop_write, engine, args, results, pure=False).result()


def _bop_step(step, engine, args, *rest):
    return step(engine.args() + args, *rest)
