"""nemo_cpp.distributed on a real Dask cluster: a LocalCluster of 2 worker processes (1
thread each) over loopback TCP, started once for this file and stopped at its end; every
test runs under a SIGALRM deadline. The catalogue's NeMOs must be `nemo encode`'s byte for
byte and the BOP files `nemo bop`'s (the time column aside), also when a worker process is
killed during the run; a rerun skips what was done. About 30 s on 2 cores under a load
average of 12, most of it the cluster's start and the reference runs of the nemo command."""
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib

import pytest

from conftest import DEMO, ROOT

try:
    import distributed
except ImportError:
    distributed = None
# Debian's distributed 2022.12 on its tornado: the LocalCluster's loop start warns.
pytestmark = pytest.mark.filterwarnings("ignore:make_current is deprecated:DeprecationWarning")
needs_dask = pytest.mark.skipif(distributed is None,
                                reason="Dask's distributed is not installed (python3-distributed)")

CLI = os.environ.get("NEMO_CLI", os.path.join(ROOT, "build", "nemo"))
OTHER_WEIGHTS = os.path.join(ROOT, "tests", "golden", "postnorm_posenc", "model.safetensors")
ENCODE = ["--num-points", "200", "--seed", "4"]
TEMPLATES = [os.path.join(DEMO, "templates", f"template_{i}.png") for i in range(5)]
DEADLINE_S = 90  # per test; a hung cluster fails the test instead of CI
# A cube of half side 0.3 (the demo object's units) as CAD model, and template 0's
# object-to-camera pose as nemo encode --anchor-pose takes it (R row-major, t).
CUBE_PLY = ("ply\nformat ascii 1.0\nelement vertex 8\nproperty float x\nproperty float y\n"
            "property float z\nelement face 6\nproperty list uchar int vertex_indices\nend_header\n"
            + "".join(" ".join("0.3" if i >> k & 1 else "-0.3" for k in range(3)) + "\n" for i in range(8))
            + "4 0 2 3 1\n4 4 5 7 6\n4 0 1 5 4\n4 2 6 7 3\n4 0 4 6 2\n4 1 3 7 5\n")
_T0 = json.loads(open(os.path.join(DEMO, "templates.json")).read())[0]["T_object_to_camera"]
ANCHOR_POSE = ",".join(str(v) for v in [_T0[r][c] for r in range(3) for c in range(3)]
                       + [_T0[r][3] for r in range(3)])


def expired(signum, frame):
    raise TimeoutError(f"test_distributed: a step ran past its {DEADLINE_S} s deadline")


@pytest.fixture(autouse=True)
def deadline():
    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(DEADLINE_S)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope="module")
def client():
    old = signal.signal(signal.SIGALRM, expired)  # the cluster starts before deadline() runs
    signal.alarm(DEADLINE_S)
    from nemo_cpp import distributed as nd

    cluster = nd.local_cluster(2, silence_logs=40)
    c = distributed.Client(cluster)
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def nemo(command, *args):
    """The nemo command on 1 thread, as the workers run (2 threads on a loaded 2-core
    machine took 3 times as long)."""
    done = subprocess.run([CLI, command, "--threads", "1", *args], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done


def kill_a_busy_worker(client, prefix):
    """SIGKILLs the process of a worker that the scheduler has a `prefix` task on (its
    nanny starts a new one); returns once one was killed."""
    pids = client.run(os.getpid)
    while True:
        for worker, keys in client.processing().items():
            if any(str(k).startswith(prefix) for k in keys):
                if worker not in pids:  # a worker started since
                    pids = client.run(os.getpid)
                if worker in pids:
                    os.kill(pids[worker], signal.SIGKILL)
                    return
        time.sleep(0.005)


def in_background(f):
    """f() on a thread; returns a join() giving its result (or raising its exception)."""
    box = {}

    def run():
        try:
            box["result"] = f()
        except BaseException as e:  # handed to join()
            box["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()

    def join():
        t.join()
        if "error" in box:
            raise box["error"]
        return box["result"]

    return t, join


# ---- without Dask -------------------------------------------------------------------------

def test_imports_without_dask(nemo_cpp):
    """nemo_cpp and nemo_cpp.distributed import when Dask cannot; the helpers say what is
    missing."""
    code = ("import sys\n"
            "class NoDask:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('dask', 'distributed'): raise ImportError(name)\n"
            "sys.meta_path.insert(0, NoDask())\n"
            "import nemo_cpp\n"
            "from nemo_cpp import distributed as nd\n"
            "try:\n"
            "    nd.encode_catalogue(None, 'a', 'b')\n"
            "except ImportError as e:\n"
            "    print(e)\n")
    package_dir = os.path.dirname(os.path.dirname(nemo_cpp.__file__))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=package_dir))
    assert done.returncode == 0, done.stderr
    assert "python3-distributed" in done.stdout


@needs_dask
def test_cluster_listens_on_loopback_only(client):
    """nd.local_cluster: the scheduler, the workers and their HTTP servers on 127.0.0.1."""
    import psutil

    me = psutil.Process()
    listening = [c.laddr for p in [me] + me.children(recursive=True)
                 for c in p.connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert len(listening) >= 5, listening  # scheduler (TCP, HTTP), 2 x worker (TCP, HTTP), ...
    assert {a.ip for a in listening} == {"127.0.0.1"}, listening


# ---- the catalogue ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    """6 objects of 2 to 4 demo templates, one of 3 with a CAD model, one with an unreadable
    image, one without images; and each good one's NeMO from the nemo command."""
    root = tmp_path_factory.mktemp("catalogue")
    objects, want = root / "objects", {}
    for k in range(6):
        folder = objects / f"obj{k}"
        folder.mkdir(parents=True)
        chosen = [TEMPLATES[(k + i) % 5] for i in range(2 + k % 3)]
        for i, src in enumerate(chosen):
            shutil.copy(src, folder / f"view_{i}.png")
        ref = root / f"ref_{k}.nemo"
        nemo("encode", "--quiet", *ENCODE, "--out", str(ref), *sorted(map(str, folder.iterdir())))
        want[f"obj{k}"] = ref.read_bytes()
    cube = objects / "cube"  # a CAD model with its views
    cube.mkdir()
    for i in range(3):
        shutil.copy(TEMPLATES[i], cube / f"view_{i}.png")
    (cube / "mesh.ply").write_text(CUBE_PLY)
    (cube / "anchor_pose.txt").write_text(ANCHOR_POSE + "\n")
    ref = root / "ref_cube.nemo"
    nemo("encode", "--quiet", *ENCODE, "--mesh", str(cube / "mesh.ply"), "--anchor-pose", ANCHOR_POSE,
         "--out", str(ref), *[str(cube / f"view_{i}.png") for i in range(3)])
    want["cube"] = ref.read_bytes()
    (objects / "broken").mkdir()
    shutil.copy(TEMPLATES[0], objects / "broken" / "a.png")
    (objects / "broken" / "b.png").write_bytes(b"not a png")
    (objects / "empty").mkdir()
    return objects, want, root


def check_catalogue(out, want):
    names = sorted(os.listdir(out))
    assert names == sorted([f"{n}.nemo" for n in want] + ["catalogue.failures.json"]), names
    for name, data in want.items():
        assert (out / f"{name}.nemo").read_bytes() == data, name
    failed = json.loads((out / "catalogue.failures.json").read_text())
    assert [f["name"] for f in failed] == ["broken", "empty"]
    assert "b.png" in failed[0]["reason"] and "0 template image(s)" in failed[1]["reason"]


@needs_dask
def test_catalogue_equals_nemo_encode_with_a_worker_killed(client, catalogue):
    from nemo_cpp import distributed as nd

    objects, want, root = catalogue
    out = root / "killed"
    thread, join = in_background(lambda: nd.encode_catalogue(client, objects, out, options=ENCODE,
                                                             progress=False))
    kill_a_busy_worker(client, "nemo-encode-")
    assert thread.is_alive(), "the run ended before a worker was killed"
    summary = join()
    assert sorted(summary.done) == sorted(want) and summary.skipped == []
    assert sorted(summary.failed) == ["broken", "empty"]
    check_catalogue(out, want)


@needs_dask
def test_catalogue_rerun_skips_what_was_done(client, catalogue):
    """A run stopped part-way: two NeMOs missing, one of other weights, a temporary file of a
    killed encode. The rerun encodes those three and skips the rest."""
    from nemo_cpp import distributed as nd

    objects, want, root = catalogue
    out = root / "resumed"
    first = nd.encode_catalogue(client, objects, out, options=ENCODE, progress=False)
    assert sorted(first.done) == sorted(want)
    (out / "obj1.nemo").unlink()
    (out / "obj4.nemo").unlink()
    nemo("encode", "--quiet", "--weights", OTHER_WEIGHTS, *ENCODE, "--out", str(out / "obj2.nemo"),
         TEMPLATES[0])
    (out / "obj3.nemo.tmp.12345").write_bytes(b"half")
    again = nd.encode_catalogue(client, objects, out, options=ENCODE, progress=False)
    assert sorted(again.done) == ["obj1", "obj2", "obj4"]
    assert sorted(again.skipped) == ["cube", "obj0", "obj3", "obj5"]
    check_catalogue(out, want)


# ---- BOP ----------------------------------------------------------------------------------

def write_png16(path, pixels, width, height):
    """A 16-bit greyscale PNG (BOP's depth images)."""
    rows = b"".join(b"\0" + struct.pack(f">{width}H", *pixels[y * width:(y + 1) * width])
                    for y in range(height))

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


@pytest.fixture(scope="module")
def bop(tmp_path_factory):
    """tests/unit/test_bop.cpp's tiny dataset, grown to 2 scenes and 4 images (the demo
    scene and templates, a cube as CAD model), its NeMOs, and `nemo bop`'s files on it."""
    d = tmp_path_factory.mktemp("bop")
    ds = d / "ds"
    (ds / "models").mkdir(parents=True)
    (ds / "models" / "obj_000001.ply").write_text(CUBE_PLY)
    (ds / "models" / "models_info.json").write_text('{"1": {"diameter": 1.04}, "2": {"diameter": 1.04}}')
    scene_k = json.loads(open(os.path.join(DEMO, "scene.json")).read())["intrinsics"]
    templates = json.loads(open(os.path.join(DEMO, "templates.json")).read())

    def cam(k):
        return {"cam_K": [k[0], 0, k[2], 0, k[1], k[3], 0, 0, 1], "depth_scale": 0.1}

    images = {1: [("scene.png", scene_k), ("templates/template_3.png", templates[3]["intrinsics"])],
              2: [("templates/template_1.png", templates[1]["intrinsics"]),
                  ("templates/template_4.png", templates[4]["intrinsics"])]}
    for scene, files in images.items():
        folder = ds / "test" / f"{scene:06d}"
        (folder / "rgb").mkdir(parents=True)
        for im, (name, _) in enumerate(files):
            shutil.copy(os.path.join(DEMO, name), folder / "rgb" / f"{im:06d}.png")
        (folder / "scene_camera.json").write_text(json.dumps({str(im): cam(k) for im, (_, k) in enumerate(files)}))
    (ds / "test" / "000001" / "depth").mkdir()  # the scene's, 160 x 160; the others have none
    write_png16(ds / "test" / "000001" / "depth" / "000000.png", [36000] * (160 * 160), 160, 160)
    # Images interleaved across the targets: nemo bop runs them in order of first target.
    targets = [(1, 0, 1, 1), (2, 1, 1, 1), (1, 1, 1, 3), (1, 0, 2, 2), (2, 0, 1, 1)]
    (ds / "targets.json").write_text(json.dumps([
        {"scene_id": s, "im_id": i, "obj_id": o, "inst_count": n} for s, i, o, n in targets]))
    (d / "nemos").mkdir()
    nemo("encode", "--quiet", "--num-points", "256", "--mesh", str(ds / "models" / "obj_000001.ply"),
         "--anchor-pose", ANCHOR_POSE, "--out", str(d / "nemos" / "obj_000001.nemo"),
         *[os.path.join(DEMO, "templates", f"template_{i}.png") for i in range(3)])
    shutil.copy(d / "nemos" / "obj_000001.nemo", d / "nemos" / "obj_000002.nemo")
    # Lenient pose settings, so that the weak bundled model gives some poses to write.
    options = ["--min-area", "16", "--keep-border", "--conf-threshold", "0", "--min-inlier-ratio", "0",
               "--min-points", "6"]
    inputs = dict(dataset=ds, split="test", targets=ds / "targets.json", nemos=d / "nemos", icp=True,
                  options=options)
    nemo("bop", "--quiet", "--dataset", str(ds), "--split", "test", "--targets", str(ds / "targets.json"),
         "--nemos", str(d / "nemos"), "--icp", *options, "--out", str(d / "cli.csv"),
         "--detections", str(d / "cli_det.json"))
    return d, inputs


def without_time(csv_text):
    return [line.rsplit(",", 1)[0] for line in csv_text.splitlines()]


def detections_without_time(path):
    dets = json.loads(path.read_text())
    for e in dets:
        assert e.pop("time") >= 0
    return dets


def check_bop(d, name):
    want, got = (d / "cli.csv").read_text(), (d / f"{name}.csv").read_text()
    assert without_time(got) == without_time(want)
    assert len(want.splitlines()) > 1, "nemo bop found no pose: the comparison would be empty"
    assert json.loads((d / "cli.failures.json").read_text()), "no failure: the comparison would be empty"
    assert (d / f"{name}.failures.json").read_bytes() == (d / "cli.failures.json").read_bytes()
    assert detections_without_time(d / f"{name}_det.json") == detections_without_time(d / "cli_det.json")
    assert not [f for f in os.listdir(d) if ".tmp." in f]


@needs_dask
def test_bop_equals_nemo_bop(client, bop):
    from nemo_cpp import distributed as nd

    d, inputs = bop
    line = nd.evaluate_bop(client, out=d / "dask.csv", detections=d / "dask_det.json", progress=False,
                           **inputs)
    assert "poses" in line and "dask.csv" in line
    check_bop(d, "dask")


@needs_dask
def test_bop_errors_are_nemo_bops(nemo_cpp, client, bop, tmp_path):
    """A bad input fails the first task with nemo bop's message, before any image runs;
    no output is written."""
    from nemo_cpp import distributed as nd

    d, inputs = bop
    with pytest.raises(nemo_cpp._core.CommandError, match="obj_000001.nemo does not exist"):
        nd.evaluate_bop(client, out=tmp_path / "bad.csv", progress=False, **dict(inputs, nemos=tmp_path))
    with pytest.raises(nemo_cpp._core.CommandError, match="--out must end in .csv"):
        nd.evaluate_bop(client, out=tmp_path / "bad.txt", progress=False, **inputs)
    assert os.listdir(tmp_path) == []


@needs_dask
def test_bop_equals_nemo_bop_with_a_worker_killed(client, bop):
    from nemo_cpp import distributed as nd

    d, inputs = bop
    thread, join = in_background(lambda: nd.evaluate_bop(client, out=d / "killed.csv",
                                                         detections=d / "killed_det.json",
                                                         progress=False, **inputs))
    kill_a_busy_worker(client, "nemo-bop-")
    assert thread.is_alive(), "the run ended before a worker was killed"
    join()
    check_bop(d, "killed")


@needs_dask
def test_examples_on_the_cluster(nemo_cpp, client, catalogue, bop):
    """examples/python/dask_catalogue.py and dask_bop.py, given this cluster's scheduler."""
    package_dir = os.path.dirname(os.path.dirname(nemo_cpp.__file__))

    def example(name, *args):
        done = subprocess.run([sys.executable, os.path.join(ROOT, "examples", "python", name),
                               "--scheduler", client.scheduler.address, "--no-progress", *args],
                              capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=package_dir))
        assert done.returncode == 0, done.stderr
        return done.stdout

    objects, want, root = catalogue
    out = root / "example"
    assert "7 encoded, 0 skipped (current), 2 failed" in example(
        "dask_catalogue.py", "--objects", str(objects), "--out", str(out), *ENCODE)
    check_catalogue(out, want)
    d, inputs = bop
    example("dask_bop.py", "--dataset", str(inputs["dataset"]), "--split", "test", "--targets",
            str(inputs["targets"]), "--nemos", str(inputs["nemos"]), "--icp", "--out", str(d / "example.csv"),
            "--detections", str(d / "example_det.json"), "--", *inputs["options"])
    check_bop(d, "example")
