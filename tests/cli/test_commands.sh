#!/usr/bin/env bash
# Every nemo command on a small golden model and the demo images, checking its outputs.
source "$(dirname "$0")/lib.sh"
cd "$TMP"
q="--quiet --threads 2"
"$NEMO" --help | grep -q "reconstruct" && pass "nemo --help lists commands"
for c in info pack encode decode pose detect reconstruct merge transform bop compare-precision; do
  "$NEMO" $c --help | grep -q "usage: nemo $c" && pass "$c --help" || bad "$c --help"
done
# OpenCV's videoio (~240 libraries) would slow every command's start: nemo loads it as a
# module for videos only (cli/video_backend.hpp), so nemo itself must not link it.
if command -v readelf >/dev/null && [ "$(head -c 4 "$NEMO" | tail -c 3)" = ELF ]; then
  readelf -d "$NEMO" > dynamic.txt
  grep -q 'NEEDED.*libopencv_videoio' dynamic.txt && bad "nemo links libopencv_videoio" \
    || pass "nemo does not link libopencv_videoio"
fi
"$NEMO" info "$W" | grep -q "format:      nemo-model" && pass "info model" || bad "info model"
"$NEMO" encode $q --weights "$W" --num-points 150 --seed 3 --out a.nemo --ply a.ply \
  "$IMGS"/templates/template_{0,1,2}.png
"$NEMO" info a.nemo | grep -q "points:      150" && pass "encode writes 150 points" || bad "encode"
head -c 3 a.ply | grep -q ply && pass "encode --ply" || bad "encode --ply"
# Same seed, same NeMO: encoding is deterministic.
"$NEMO" encode $q --weights "$W" --num-points 150 --seed 3 --out a2.nemo "$IMGS"/templates/template_{0,1,2}.png
cmp -s a.nemo a2.nemo && pass "encode is deterministic" || bad "encode deterministic"
"$NEMO" decode $q --weights "$W" --nemo a.nemo --out-dir dec "$IMGS/templates/template_3.png" "$IMGS/scene.png"
for f in outputs.safetensors decode.json query0_masks.png query1_conf.png query1_pointmap.png; do
  [ -s dec/$f ] && pass "decode wrote $f" || bad "decode wrote $f"
done
# --precision bf16 and int8 decode the same NeMO (no --force) and say so in their progress line.
for p in bf16 int8; do
  "$NEMO" decode --threads 2 --precision $p --weights "$W" --nemo a.nemo --out-dir dec_$p --no-pictures \
    "$IMGS/templates/template_3.png" 2> dec_$p.log
  [ -s dec_$p/outputs.safetensors ] && grep -q "$p) in" dec_$p.log && pass "decode --precision $p" \
    || bad "decode --precision $p"
done
"$NEMO" decode --help | grep -q -- "--precision f32|bf16|int8" && "$NEMO" decode --help | grep -q "compare-precision" \
  && pass "decode --help lists --precision and int8's measure" || bad "decode --help --precision"
"$NEMO" info dec/outputs.safetensors | grep -q "queries:     2" && pass "outputs hold 2 rows" || bad "outputs rows"
"$NEMO" pose $q --outputs dec/outputs.safetensors --row 1 --intrinsics 156.2,156.2,80,80 \
  --box 66,76,127,137 --json p1.json
grep -q '"poses"' p1.json && grep -q '"valid_points"' p1.json && pass "pose --outputs" || bad "pose --outputs"
"$NEMO" pose $q --weights "$W" --nemo a.nemo --image "$IMGS/scene.png" --intrinsics 156.2,156.2,80,80 \
  --box 66,76,127,137 --json p2.json --picture p2.png --conf-threshold 0
grep -q '"inlier_ratio"' p2.json && [ -s p2.png ] && pass "pose with model" || bad "pose with model"
"$NEMO" detect $q --weights "$W" --nemo a.nemo --image "$IMGS/scene.png" --out-dir det \
  --window-divisors 1 --intrinsics 156.2,156.2,80,80
[ -s det/detections.json ] && [ -s det/detections.png ] && [ -s det/masks.png ] && pass "detect" || bad "detect"
"$NEMO" reconstruct $q --weights "$W" --nemo a.nemo --out r.ply --ascii --intrinsics 94.7,94.7,29.9,34.0 \
  --json r.json --conf-threshold 0 "$IMGS"/templates/template_{3,4}.png
head -1 r.ply | grep -q ply && grep -q '"views"' r.json && pass "reconstruct" || bad "reconstruct"
"$NEMO" encode $q --weights "$W" --num-points 50 --seed 4 --out b.nemo "$IMGS"/templates/template_{0,1}.png
"$NEMO" merge $q --weights "$W" --out m.nemo a.nemo b.nemo
"$NEMO" info m.nemo | grep -q "points:      200" && pass "merge adds points" || bad "merge"
"$NEMO" transform $q --weights "$W" --nemo a.nemo --out t.nemo --axis-angle 0,0,1.5707963 --translation 0.1,0,0 --scale 2
"$NEMO" info t.nemo | grep -q "points:      150" && pass "transform" || bad "transform"
finish
