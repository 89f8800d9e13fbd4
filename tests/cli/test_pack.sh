#!/usr/bin/env bash
# nemo pack: a pre-packed copy gives byte-identical NeMOs and maps, loads in its own
# precision, and the wrong uses fail with one line and no output file.
source "$(dirname "$0")/lib.sh"
cd "$TMP"
q="--quiet --threads 2"
"$NEMO" pack --help | grep -q -- "--out FILE" && "$NEMO" pack --help | grep -q -- "--precision f32|bf16|int8" \
  && pass "pack --help lists --out and --precision" || bad "pack --help"
"$NEMO" pack $q --weights "$W2" --out p.safetensors
"$NEMO" info p.safetensors | grep -q "pre-packed:  f32 panels" && pass "info shows the record" || bad "info pre-packed"
"$NEMO" info p.safetensors | grep -q "identity:    file fingerprint" && pass "info shows the source's identity" \
  || bad "info identity"
"$NEMO" info --check p.safetensors >/dev/null && pass "info --check loads the copy" || bad "info --check copy"
for w in "$W2" p.safetensors; do
  "$NEMO" encode $q --weights "$w" --num-points 120 --seed 5 --out "$(basename "$w").nemo" \
    "$IMGS"/templates/template_{0,1,2}.png
done
cmp -s "$(basename "$W2").nemo" p.safetensors.nemo && pass "encode: the same NeMO bytes" || bad "encode differs"
for w in "$W2" p.safetensors; do
  "$NEMO" decode $q --weights "$w" --nemo p.safetensors.nemo --out-dir "d_$(basename "$w")" --no-pictures \
    "$IMGS/scene.png"
done
cmp -s "d_$(basename "$W2")/outputs.safetensors" d_p.safetensors/outputs.safetensors \
  && pass "decode: the same maps" || bad "decode differs"
# A bf16 or int8 copy loads in its precision without --precision, gives the maps of a plain
# load in that precision, and refuses another precision naming the file.
for p in bf16 int8; do
  "$NEMO" pack $q --weights "$W2" --precision $p --out p_$p.safetensors
  "$NEMO" info p_$p.safetensors | grep -q "pre-packed:  $p panels" && pass "info shows a $p copy" || bad "info $p copy"
  "$NEMO" decode --threads 2 --weights p_$p.safetensors --nemo p.safetensors.nemo --out-dir dp_$p --no-pictures \
    "$IMGS/scene.png" 2> dp_$p.log
  grep -q "$p) in" dp_$p.log && pass "a $p copy loads as $p" || bad "$p copy precision"
  "$NEMO" decode $q --weights "$W2" --precision $p --nemo p.safetensors.nemo --out-dir dw_$p --no-pictures "$IMGS/scene.png"
  cmp -s dp_$p/outputs.safetensors dw_$p/outputs.safetensors && pass "a $p copy: the maps of a plain $p load" \
    || bad "$p copy maps differ"
  expect_fail "a $p copy at another precision" "p_$p.safetensors.*pre-packed for precision $p, loaded with f32" \
    "$NEMO" decode $q --weights p_$p.safetensors --precision f32 --nemo p.safetensors.nemo --out-dir dx "$IMGS/scene.png"
done
expect_fail "pack a packed file" "pre-packed already" "$NEMO" pack $q --weights p.safetensors --out again.safetensors
[ ! -e again.safetensors ] && pass "no output after a failed pack" || bad "failed pack left a file"
cp "$W2" w.safetensors
expect_fail "--out is --weights" "is the weights file itself" "$NEMO" pack $q --weights w.safetensors --out ./w.safetensors
expect_fail "no --out" "missing --out" "$NEMO" pack $q --weights "$W2"
# The packing cache, as a user meets it: one line when a first load packs, silence after,
# one line and a plain load when the copy is damaged or cannot be written.
c="$TMP/cache"
NEMO_CACHE_DIR=$c "$NEMO" info --check "$W2" >/dev/null 2>first.log
[ "$(wc -l <first.log)" -eq 1 ] && grep -q "^nemo-cpp: packed .*prenorm_bnout/model.safetensors for fast loading, once: $c/" first.log \
  && pass "a first load packs into the cache, one line" || bad "first load: $(cat first.log)"
NEMO_CACHE_DIR=$c "$NEMO" decode $q --weights "$W2" --nemo p.safetensors.nemo --out-dir dc --no-pictures \
  "$IMGS/scene.png" 2>hit.log
[ ! -s hit.log ] && cmp -s "d_$(basename "$W2")/outputs.safetensors" dc/outputs.safetensors \
  && pass "a later load maps the copy: silent, the same maps" || bad "cache hit: $(cat hit.log)"
for f in "$c"/*.safetensors; do head -c 1000 "$f" >"$f.cut" && mv "$f.cut" "$f"; done
NEMO_CACHE_DIR=$c "$NEMO" info --check "$W2" >/dev/null 2>cut.log
grep -q "^nemo-cpp: cannot use the cached packing of .*; packing it again" cut.log \
  && pass "a truncated copy is packed again" || bad "truncated copy: $(cat cut.log)"
: >blocker
NEMO_CACHE_DIR=$PWD/blocker/c "$NEMO" info --check "$W2" >/dev/null 2>ro.log
[ "$(wc -l <ro.log)" -eq 1 ] && grep -q "^nemo-cpp: cannot cache the packed weights of .*loaded without the cache" ro.log \
  && pass "an unwritable cache: a plain load, one line" || bad "unwritable cache: $(cat ro.log)"
# Each precision has its own copy: an int8 load packs one more (one line), a later one maps it.
rm -rf "$c"
NEMO_CACHE_DIR=$c "$NEMO" info --check "$W2" >/dev/null 2>/dev/null
NEMO_CACHE_DIR=$c "$NEMO" decode --threads 2 --precision int8 --weights "$W2" --nemo p.safetensors.nemo \
  --out-dir dc8 --no-pictures "$IMGS/scene.png" 2>int8.log
grep -q "^nemo-cpp: packed .* for fast loading, once: $c/.*\.int8\.safetensors" int8.log \
  && [ "$(ls "$c"/*.safetensors | wc -l)" -eq 2 ] && pass "an int8 load packs its own copy" \
  || bad "int8 cache: $(cat int8.log; ls "$c")"
NEMO_CACHE_DIR=$c "$NEMO" decode $q --precision int8 --weights "$W2" --nemo p.safetensors.nemo --out-dir dc8b \
  --no-pictures "$IMGS/scene.png" 2>int8b.log
[ ! -s int8b.log ] && cmp -s dc8/outputs.safetensors dc8b/outputs.safetensors && cmp -s dw_int8/outputs.safetensors dc8b/outputs.safetensors \
  && pass "a later int8 load maps it: silent, the same maps" || bad "int8 cache hit: $(cat int8b.log)"
NEMO_CACHE_DIR=off "$NEMO" info --check "$W2" >/dev/null 2>off.log
[ ! -s off.log ] && pass "NEMO_CACHE_DIR=off: no cache" || bad "cache off: $(cat off.log)"
finish
