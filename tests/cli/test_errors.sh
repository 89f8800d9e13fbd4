#!/usr/bin/env bash
# Bad input a user can give: one clear line on stderr, non-zero exit, no partial output.
source "$(dirname "$0")/lib.sh"
cd "$TMP"
T="$IMGS/templates"
"$NEMO" encode --quiet --weights "$W" --num-points 64 --out a.nemo "$T/template_0.png" "$T/template_1.png"
expect_fail "unknown command" "unknown command" "$NEMO" frobnicate
expect_fail "unknown option" "unknown option --frob" "$NEMO" encode --frob
expect_fail "missing weights" "no-such.safetensors" "$NEMO" encode --weights no-such.safetensors --num-points 8 --out x.nemo "$T/template_0.png"
expect_fail "weights is an image" "template_0.png" "$NEMO" encode --weights "$T/template_0.png" --num-points 8 --out x.nemo "$T/template_0.png"
expect_fail "NeMO given as weights" "nemo-model|format" "$NEMO" encode --weights a.nemo --num-points 8 --out x.nemo "$T/template_0.png"
expect_fail "zero templates" "no template images" "$NEMO" encode --weights "$W" --num-points 8 --out x.nemo
expect_fail "points and num-points" "exactly one of" "$NEMO" encode --weights "$W" --num-points 8 --points p.st --out x.nemo "$T/template_0.png"
expect_fail "bad precision" "precision must be f32, bf16 or int8, got \"fp16\"" "$NEMO" encode --weights "$W" --precision fp16 --num-points 8 --out x.nemo "$T/template_0.png"
expect_fail "bad num-points" "num-points" "$NEMO" encode --weights "$W" --num-points abc --out x.nemo "$T/template_0.png"
printf 'not an image' > broken.png
expect_fail "unreadable image" "broken.png" "$NEMO" encode --weights "$W" --num-points 8 --out x.nemo broken.png
expect_fail "missing image" "nope.png" "$NEMO" decode --weights "$W" --nemo a.nemo --out-dir d nope.png
expect_fail "NeMO from other weights" "fingerprint|other weights|encoded with" "$NEMO" decode --quiet --weights "$W2" --nemo a.nemo --out-dir d2 "$T/template_2.png"
[ ! -e d2/outputs.safetensors ] && pass "no outputs after fingerprint error" || bad "partial outputs"
expect_fail "nemo file is weights" "nemo-object|format" "$NEMO" decode --weights "$W" --nemo "$W" --out-dir d3 "$T/template_2.png"
expect_fail "non-square box" "square" "$NEMO" pose --weights "$W" --nemo a.nemo --image "$IMGS/scene.png" --intrinsics 600,600,320,240 --box 0,0,100,50 --json p.json
expect_fail "bad intrinsics" "intrinsics" "$NEMO" pose --weights "$W" --nemo a.nemo --image "$IMGS/scene.png" --intrinsics 600,600,320 --box 0,0,100,100 --json p.json
expect_fail "negative focal" "focal" "$NEMO" pose --weights "$W" --nemo a.nemo --image "$IMGS/scene.png" --intrinsics -600,600,320,240 --box 0,0,100,100 --json p.json
[ ! -e p.json ] && pass "no pose JSON after errors" || bad "partial pose JSON"
expect_fail "outputs not outputs" "decoder-output|format" "$NEMO" pose --outputs a.nemo --intrinsics 600,600,320,240 --box 0,0,100,100 --json p.json
expect_fail "output dir missing" "does not exist" "$NEMO" encode --weights "$W" --num-points 8 --out /nonexistent/dir/x.nemo "$T/template_0.png"
head -c 1000 a.nemo > trunc.nemo
expect_fail "truncated NeMO" "trunc.nemo" "$NEMO" info trunc.nemo
# A nemo without its video module (a copy alone in a folder): a video file, a camera or
# --out-video fails with one line naming the module; image sequences need no module.
if [ "$(head -c 4 "$NEMO" | tail -c 3)" = ELF ]; then  # not the emulator's wrapper script
  mkdir -p alone/bin && cp "$NEMO" alone/bin/nemo
  printf 'not a video' > clip.mp4
  track=(alone/bin/nemo track --quiet --threads 2 --weights "$W" --nemo a.nemo --intrinsics 94.7,94.7,29.9,34.0)
  missing="libnemo_videoio\.so: cannot open shared object file|built without OpenCV's videoio"
  expect_fail "video without the module" "clip.mp4: .*($missing)" "${track[@]}" --video clip.mp4 --out v.jsonl
  expect_fail "camera without the module" "camera 0 .*($missing)" "${track[@]}" --camera 0 --out v.jsonl
  expect_fail "out-video without the module" "v.avi: .*($missing)" "${track[@]}" --video "$T" --out v.jsonl \
    --out-video v.avi
  [ ! -e v.jsonl ] && [ ! -e v.avi ] && pass "no track outputs after module errors" || bad "partial track outputs"
  "${track[@]}" --video "$T" --max-frames 2 --out seq.jsonl
  [ "$(wc -l < seq.jsonl)" -eq 2 ] && pass "image directory without the module" || bad "image directory without the module"
fi
ls | grep -q '\.tmp\.' && bad "temporary files left: $(ls | grep '\.tmp\.')" || pass "no temporary files left"
finish
