# Shared by the CLI tests: $1 = the nemo binary, $2 = the source tree.
set -euo pipefail
NEMO=$1
SRC=$2
GOLDEN=$SRC/tests/golden
W=$GOLDEN/postnorm_posenc/model.safetensors
W2=$GOLDEN/prenorm_bnout/model.safetensors
IMGS=$SRC/weights/default/demo
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
failures=0
pass() { echo "ok: $1"; }
bad() { echo "FAIL: $1" >&2; failures=$((failures + 1)); }
# expect_fail NAME PATTERN CMD...: exit non-zero, exactly one stderr line matching PATTERN;
# the exit status is left in $fail_status.
expect_fail() {
  local name=$1 pattern=$2; shift 2
  local status=0
  "$@" >"$TMP/out" 2>"$TMP/err" || status=$?
  fail_status=$status
  if [ "$status" -eq 0 ]; then bad "$name: exited 0"; return; fi
  if [ "$(wc -l <"$TMP/err")" -ne 1 ]; then bad "$name: stderr has $(wc -l <"$TMP/err") lines: $(cat "$TMP/err")"; return; fi
  if ! grep -qE "$pattern" "$TMP/err"; then bad "$name: stderr '$(cat "$TMP/err")' lacks /$pattern/"; return; fi
  pass "$name"
}
finish() {
  if [ "$failures" -ne 0 ]; then echo "$failures CLI check(s) failed" >&2; exit 1; fi
  echo "all CLI checks passed"
}
