#!/usr/bin/env bash
# nemo compare-precision on a small golden model: a precision against itself differs by
# nothing and passes; int8 against f32 differs by a finite, nonzero amount; the verdict
# follows the bounds in the exit status (0 within, 1 beyond); mistakes fail with one line
# and status 2.
source "$(dirname "$0")/lib.sh"
cd "$TMP"
q="--quiet --threads 2"
T="$IMGS/templates"
"$NEMO" encode $q --weights "$W" --num-points 150 --seed 3 --out a.nemo "$T"/template_{0,1,2}.png
"$NEMO" compare-precision --help | grep -q "over the pixels where the --against modal mask is > 0.5" \
  && pass "--help says what pts3d's error is" || bad "compare-precision --help"

status=0
"$NEMO" compare-precision $q --weights "$W" --nemo a.nemo --precision f32 --against f32 \
  "$T/template_3.png" >same.txt || status=$?
[ "$status" -eq 0 ] && grep -q "template_3.png: pts3d 0.000e+00 (.* pixels), modal 100.00 %, amodal 100.00 %" same.txt \
  && tail -1 same.txt | grep -q "^within bounds: f32 against f32 on 1 image(s): worst pts3d error 0.000e+00" \
  && pass "f32 against f32: no difference, within bounds" || bad "f32 against f32 ($status): $(cat same.txt)"

# int8 (the default) against f32 (the default), with the poses and the JSON.
status=0
"$NEMO" compare-precision --threads 2 --weights "$W" --nemo a.nemo --json c.json --intrinsics 94.7,94.7,29.9,34.0 \
  --conf-threshold 0 --min-inlier-ratio 0 "$T/template_3.png" "$T/template_4.png" >int8.txt 2>int8.log || status=$?
[ "$(wc -l <int8.txt)" -eq 3 ] && grep -q "^image 2/2: " int8.log && pass "a line per image and the verdict; progress on stderr" \
  || bad "int8 output: $(cat int8.txt int8.log)"
/usr/bin/python3 - c.json "$status" <<'PY' && pass "int8 against f32: finite nonzero differences, verdict by the bounds" || bad "int8 JSON"
import json, math, sys
j = json.load(open(sys.argv[1]))
assert j["precision"] == "int8" and j["against"] == "f32", j
assert len(j["images"]) == 2
for e in j["images"]:
    assert math.isfinite(e["pts3d_relative_error"]) and 0 < e["pts3d_relative_error"] < 1, e
    assert 0 < e["pts3d_pixels"] and not e["pts3d_all_pixels"], e
    assert 50 < e["modal_agreement_percent"] <= 100 and 50 < e["amodal_agreement_percent"] <= 100, e
    assert e["pose"]["ok"] and e["pose"]["ok_against"], e
    assert math.isfinite(e["pose"]["rotation_deg"]) and e["pose"]["translation"] >= 0, e
worst = max(e["pts3d_relative_error"] for e in j["images"])
agree = min(min(e["modal_agreement_percent"], e["amodal_agreement_percent"]) for e in j["images"])
assert j["worst_pts3d_error"] == worst and j["worst_mask_agreement_percent"] == agree, j
within = worst <= 0.05 and agree >= 98
assert j["within_bounds"] == within and int(sys.argv[2]) == (0 if within else 1), (j, sys.argv[2])
PY
# A bound below the measured error: beyond bounds, status 1.
status=0
"$NEMO" compare-precision $q --weights "$W" --nemo a.nemo --max-pts3d-error 1e-9 "$T/template_3.png" >tight.txt \
  || status=$?
[ "$status" -eq 1 ] && tail -1 tight.txt | grep -q "^BEYOND BOUNDS: int8 against f32" && pass "beyond a bound: status 1" \
  || bad "tight bound ($status): $(cat tight.txt)"

# Mistakes: one line, status 2 (1 is the verdict's).
expect_status2() {
  expect_fail "$@"
  [ "$fail_status" -eq 2 ] && pass "$1: status 2" || bad "$1: status $fail_status"
}
expect_status2 "missing NeMO" "no-such.nemo" "$NEMO" compare-precision $q --weights "$W" --nemo no-such.nemo "$T/template_3.png"
expect_status2 "unknown precision" "against must be f32, bf16 or int8, got \"fp16\"" \
  "$NEMO" compare-precision $q --weights "$W" --nemo a.nemo --against fp16 "$T/template_3.png"
expect_status2 "no images" "no images given" "$NEMO" compare-precision $q --weights "$W" --nemo a.nemo
expect_status2 "a mask bound outside 0-100" "min-mask-agreement" \
  "$NEMO" compare-precision $q --weights "$W" --nemo a.nemo --min-mask-agreement 101 "$T/template_3.png"
finish
