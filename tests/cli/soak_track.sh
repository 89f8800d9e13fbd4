#!/usr/bin/env bash
# nemo track's memory is steady: after 200 frames of warm-up, its peak RSS (VmHWM) grows by
# at most 2 MB over the next 5,000 frames (a small golden model, frames read in order from
# an image sequence, a fixed box, 20 RANSAC draws; ~30 s on one core). Sampled from /proc
# while the run writes its lines.
# Native builds only (tests/CMakeLists.txt): sanitizers and the emulator change the figure.
# The same check on another model (the vitb14 figure): NEMO_SOAK_WEIGHTS=W, with
# NEMO_SOAK_THREADS (default 1) and NEMO_SOAK_SECONDS (the time allowed, default 300).
source "$(dirname "$0")/lib.sh"
W=${NEMO_SOAK_WEIGHTS:-$W}
cd "$TMP"
T="$IMGS/templates"
"$NEMO" encode --quiet --weights "$W" --num-points 64 --out a.nemo "$T/template_0.png" "$T/template_1.png"
mkdir frames
/usr/bin/python3 -c "import os, sys; [os.symlink(sys.argv[1], f'frames/f{i:04d}.png') for i in range(5400)]" "$IMGS/scene.png"
"$NEMO" track --quiet --threads "${NEMO_SOAK_THREADS:-1}" --weights "$W" --nemo a.nemo --box 66,76,127,137 --ransac-iterations 20 \
  --intrinsics 156.21,156.21,80,80 --video frames --out soak.jsonl &
pid=$!
if /usr/bin/python3 - "$pid" soak.jsonl "${NEMO_SOAK_SECONDS:-300}" <<'PY'
import sys, time
pid, path, allowed = sys.argv[1], sys.argv[2], float(sys.argv[3])
def lines():
    try:
        with open(path, "rb") as f:
            return f.read().count(b"\n")
    except FileNotFoundError:
        return 0
def peak_kb():
    for l in open(f"/proc/{pid}/status"):
        if l.startswith("VmHWM:"):
            return int(l.split()[1])
start = time.time()
warm = None
while time.time() - start < allowed:
    n = lines()
    if warm is None and n >= 200:
        warm = (n, peak_kb())
    if warm and n >= warm[0] + 5000:
        grown = peak_kb() - warm[1]
        print(f"peak RSS {warm[1]} kB after {warm[0]} frames, +{grown} kB after {n} "
              f"({time.time() - start:.1f} s)")
        sys.exit(0 if grown <= 2048 else 1)
    time.sleep(0.01)
sys.exit(f"the run did not reach 5,200 frames in {allowed:.0f} s")
PY
then pass "peak RSS steady over 5,000 frames"; else bad "peak RSS grew"; fi
kill "$pid" 2>/dev/null || true
wait "$pid" 2>/dev/null || true
finish
