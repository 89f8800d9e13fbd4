#!/usr/bin/env bash
# The checkpoint identity (docs/weights.md): the converter's F32 and BF16 files of one
# checkpoint share metadata checkpoint_id, so a NeMO encoded with one decodes with the other
# without --force; another checkpoint, or a file without checkpoint_id (identified by its
# fingerprint as before), is still refused; a malformed checkpoint_id is refused naming the file.
source "$(dirname "$0")/lib.sh" "$@"
cd "$TMP"
T="$IMGS/templates"
CONVERT="/usr/bin/python3 $SRC/weights/convert_checkpoint.py"
# A Lightning-style checkpoint of each golden model (state_dict with `model.`, plain config).
/usr/bin/python3 - "$SRC/weights" "$W" a.pth "$W2" b.pth <<'PY'
import json, sys
sys.path.insert(0, sys.argv[1])
import torch
import safetensors_io as st
for src, out in zip(sys.argv[2::2], sys.argv[3::2]):
    tensors, meta, _ = st.load(src)
    torch.save({"state_dict": {"model." + k: v for k, v in tensors.items()},
                "hyper_parameters": {"config": json.loads(meta["config"])}}, out)
PY
$CONVERT a.pth a-f32.safetensors --dtype f32 >/dev/null
$CONVERT a.pth a-bf16.safetensors --dtype bf16 >/dev/null
$CONVERT b.pth b-f32.safetensors --dtype f32 >/dev/null
id_of() { "$NEMO" info "$1" | sed -n 's/^identity: *//p'; }
A=$(id_of a-f32.safetensors)
[[ "$A" =~ ^checkpoint:[0-9a-f]{32}$ ]] && pass "info shows the checkpoint identity ($A)" || bad "identity line: '$A'"
[ "$(id_of a-bf16.safetensors)" = "$A" ] && pass "f32 and bf16 files share it" || bad "bf16 identity $(id_of a-bf16.safetensors) != $A"
[ "$(id_of b-f32.safetensors)" != "$A" ] && pass "another checkpoint has another" || bad "b has the same identity"
id_of "$W" | grep -q "file fingerprint" && pass "a file without checkpoint_id: the file fingerprint" || bad "golden identity: $(id_of "$W")"

"$NEMO" encode --quiet --weights a-f32.safetensors --num-points 64 --out a.nemo "$T/template_0.png" "$T/template_1.png"
"$NEMO" info a.nemo | grep -q "^model: *$A$" && pass "the NeMO records the identity" || bad "nemo info a.nemo: $("$NEMO" info a.nemo | grep model)"
"$NEMO" decode --quiet --weights a-bf16.safetensors --nemo a.nemo --out-dir d --no-pictures "$T/template_2.png" &&
  [ -e d/outputs.safetensors ] && pass "encoded with f32, decoded with bf16 without --force" || bad "cross-dtype decode failed"
expect_fail "another checkpoint is refused" "encoded with other weights.*checkpoint id ${A#checkpoint:}.*b-f32.safetensors: checkpoint id" \
  "$NEMO" decode --quiet --weights b-f32.safetensors --nemo a.nemo --out-dir d2 "$T/template_2.png"
expect_fail "a file without checkpoint_id is refused" "encoded with other weights.*file fingerprint [0-9a-f]{16}" \
  "$NEMO" decode --quiet --weights "$W" --nemo a.nemo --out-dir d3 "$T/template_2.png"
"$NEMO" encode --quiet --weights "$W" --num-points 64 --out w.nemo "$T/template_0.png"
"$NEMO" decode --quiet --weights "$W" --nemo w.nemo --out-dir d4 --no-pictures "$T/template_2.png" &&
  pass "a file without checkpoint_id decodes its own NeMO (fingerprint)" || bad "fingerprint decode failed"
expect_fail "a fingerprint NeMO with a checkpoint file is refused" "file fingerprint.*checkpoint id" \
  "$NEMO" decode --quiet --weights a-bf16.safetensors --nemo w.nemo --out-dir d5 "$T/template_2.png"
"$NEMO" transform --quiet --weights a-bf16.safetensors --nemo a.nemo --scale 2 --out t.nemo &&
  pass "transform with the bf16 file without --force" || bad "transform with the bf16 file failed"

# A malformed checkpoint_id: refused, naming the file, by every command that reads it.
/usr/bin/python3 - "$SRC/weights" a-bf16.safetensors bad.safetensors <<'PY'
import sys
sys.path.insert(0, sys.argv[1])
import safetensors_io as st
tensors, meta, dts = st.load(sys.argv[2])
meta["checkpoint_id"] = "not-a-digest"
st.save(sys.argv[3], tensors, dtypes=dts, metadata=meta)
PY
expect_fail "malformed checkpoint_id (decode)" "bad.safetensors: metadata checkpoint_id \"not-a-digest\" .*hex digits" \
  "$NEMO" decode --quiet --weights bad.safetensors --nemo a.nemo --out-dir d6 "$T/template_2.png"
expect_fail "malformed checkpoint_id (info)" "bad.safetensors: metadata checkpoint_id" "$NEMO" info bad.safetensors
[ ! -e d6 ] || [ ! -e d6/outputs.safetensors ] && pass "no outputs after the error" || bad "partial outputs"
finish
