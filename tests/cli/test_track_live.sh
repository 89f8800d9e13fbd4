#!/usr/bin/env bash
# nemo track's JSON lines as another process reads them while it runs: --out - carries the
# lines alone on stdout; a file is appended to; a reader polling the file during a run sees
# only whole lines, and a run killed with SIGKILL leaves every line it finished.
source "$(dirname "$0")/lib.sh"
cd "$TMP"
T="$IMGS/templates"
"$NEMO" encode --quiet --weights "$W" --num-points 64 --out a.nemo "$T/template_0.png" "$T/template_1.png"
mkdir frames
/usr/bin/python3 -c "import os, sys; [os.symlink(sys.argv[1], f'frames/f{i:04d}.png') for i in range(500)]" "$IMGS/scene.png"
track=("$NEMO" track --threads 1 --weights "$W" --nemo a.nemo --intrinsics 156.21,156.21,80,80 --video frames)
# whole_lines FILE MIN: every line of FILE is a JSON object with "frame", the file ends in a
# newline, and it holds at least MIN lines.
whole_lines() {
  /usr/bin/python3 - "$1" "$2" <<'PY'
import json, sys
data = open(sys.argv[1], "rb").read()
assert data.endswith(b"\n"), "the file ends inside a line"
lines = data.decode().splitlines()
assert len(lines) >= int(sys.argv[2]), f"{len(lines)} lines"
for l in lines:
    assert "frame" in json.loads(l)
PY
}

"${track[@]}" --max-frames 3 --out - >stdout.txt 2>stderr.txt
[ "$(wc -l <stdout.txt)" -eq 3 ] && whole_lines stdout.txt 3 && pass "--out -: stdout holds the JSON lines alone" \
  || bad "--out -: stdout is $(head -c 300 stdout.txt)"
grep -q "frames/s\|frame(s)" stderr.txt && pass "--out -: progress on stderr" || bad "--out -: stderr $(cat stderr.txt)"

"${track[@]}" --quiet --max-frames 2 --out append.jsonl
"${track[@]}" --quiet --max-frames 2 --out append.jsonl
[ "$(wc -l <append.jsonl)" -eq 4 ] && whole_lines append.jsonl 4 && pass "a file is appended to" \
  || bad "append: $(wc -l <append.jsonl) lines"

# A reader polls the file while the run writes it, then kills the run with SIGKILL.
"${track[@]}" --quiet --out live.jsonl &
pid=$!
if /usr/bin/python3 - live.jsonl <<'PY'
import json, os, sys, time
seen, deadline = b"", time.time() + 120
while time.time() < deadline:
    if os.path.exists(sys.argv[1]):
        seen = open(sys.argv[1], "rb").read()
        assert seen == b"" or seen.endswith(b"\n"), "the reader saw half a line"
        for l in seen.decode().splitlines():
            json.loads(l)
        if seen.count(b"\n") >= 5:
            sys.exit(0)
    time.sleep(0.005)
sys.exit("no 5 lines within 120 s")
PY
then pass "a reader during the run sees whole lines"; else bad "reader during the run"; fi
kill -9 "$pid" 2>/dev/null || true
wait "$pid" 2>/dev/null || true
n=$(wc -l <live.jsonl)
[ "$n" -lt 500 ] && whole_lines live.jsonl 5 && pass "killed with SIGKILL after $n frames: whole lines kept" \
  || bad "after SIGKILL ($n lines): $(tail -c 200 live.jsonl)"
finish
