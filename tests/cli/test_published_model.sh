# scripts/get-published-model on a clone-like folder: a golden model's checkpoint in the
# published layout (torch 2.x zip records, unused tensors; tests/reference/test_published.py)
# split into checkpoints/part_* as the official repository ships it.
source "$(dirname "$0")/lib.sh" "$@"
GET=$SRC/scripts/get-published-model
export NEMO_BIN=$NEMO
clone=$TMP/NeMO
mkdir -p "$clone/checkpoints"
/usr/bin/python3 -c 'import sys; sys.path.insert(0, sys.argv[1]); import test_published as P
P.write_published_checkpoint(sys.argv[2])' "$SRC/tests/reference" "$TMP/checkpoint.pth"
(cd "$clone/checkpoints" && split -b 200000 "$TMP/checkpoint.pth" part_)
[ "$(ls "$clone/checkpoints" | wc -l)" -ge 3 ] || bad "expected at least 3 shards"

"$GET" "$clone" "$TMP/model" >"$TMP/out" 2>"$TMP/err" || bad "get-published-model failed: $(cat "$TMP/err")"
grep -q "^format: *nemo-model" "$TMP/out" && grep -q "skipped 4 state_dict entries" "$TMP/out" &&
  pass "get-published-model: converts and prints nemo info" || bad "output: $(cat "$TMP/out")"
[ "$(ls -A "$TMP/model")" = model.safetensors ] && pass "only model.safetensors left" ||
  bad "left in OUT_DIR: $(ls -A "$TMP/model")"
"$NEMO" info --check "$TMP/model/model.safetensors" >/dev/null && pass "model loads (info --check builds it)" ||
  bad "model does not load"

# A missing shard, a truncated shard, a truncated last shard: one line, exit 1, no output.
broken() {  # broken NAME PATTERN EDIT...: copy the clone, apply EDIT in its checkpoints, run
  local name=$1 pattern=$2; shift 2
  rm -rf "$TMP/broken" && cp -r "$clone" "$TMP/broken"
  (cd "$TMP/broken/checkpoints" && "$@")
  expect_fail "$name" "$pattern" "$GET" "$TMP/broken" "$TMP/none"
  [ ! -e "$TMP/none" ] || bad "$name: left $TMP/none"
}
broken "missing shard" "^get-published-model: join_shards: a shard is missing .*part_ac comes after part_aa" rm part_ab
broken "truncated shard" "^get-published-model: join_shards: shard .*part_ab is truncated" truncate -s 1000 part_ab
last=$(ls "$clone/checkpoints" | tail -1)
broken "truncated last shard" "is the last shard .*$last truncated" truncate -s -100 "$last"
expect_fail "no clone" "^get-published-model: $TMP/nowhere/checkpoints: no such directory" "$GET" "$TMP/nowhere"
# A needed tensor missing from the file: named (here by the engine's loader).
/usr/bin/python3 -c 'import sys, torch; sys.path.insert(0, sys.argv[1]); import test_published as P
P.write_published_checkpoint(sys.argv[2]); c = torch.load(sys.argv[2])
del c["state_dict"]["model.backbone.norm.bias"]; P.save_as_torch2(c, sys.argv[2])' \
  "$SRC/tests/reference" "$TMP/lacking.pth"
rm -rf "$TMP/lacking" && mkdir -p "$TMP/lacking/checkpoints" && cp "$TMP/lacking.pth" "$TMP/lacking/checkpoints/part_aa"
expect_fail "missing tensor" "cannot load the converted model: .*backbone.norm.bias" "$GET" "$TMP/lacking" "$TMP/none"
"$GET" --help | grep -q "usage: scripts/get-published-model CLONE" && pass "--help" || bad "--help"
finish
