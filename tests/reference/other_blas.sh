#!/usr/bin/env bash
# The reference tests that compare numbers, run again under every BLAS installed here other
# than the one PyTorch loads by default, so that no bound can come to hold for one BLAS only
# (issue: the suite was red where OpenBLAS is the system BLAS). Installs nothing: exits 77
# (CTest: skipped) when there is no second BLAS. Debian keeps each BLAS in a folder of its
# own beside the default's (blas/, openblas-pthread/, openblas-openmp/, blis-*/ ...);
# LD_LIBRARY_PATH puts another one first, and each run checks that it did.
set -euo pipefail
cd "$(dirname "$0")/../.."
py=/usr/bin/python3
loaded_blas() {  # the BLAS library file PyTorch has mapped
  "$py" -c 'import torch, os
paths = {l.split()[-1] for l in open("/proc/self/maps") if "blas" in l.rsplit("/", 1)[-1]}
print(os.path.realpath(sorted(paths)[0]) if paths else "")'
}
default=$(loaded_blas)
[ -n "$default" ] || { echo "other_blas: PyTorch maps no BLAS library; nothing to vary"; exit 77; }
echo "other_blas: default BLAS $default"
ran=0
for lib in "$(dirname "$(dirname "$default")")"/*/libblas.so.3; do
  dir=$(dirname "$lib")
  [ "$(realpath "$dir")" = "$(dirname "$default")" ] && continue
  got=$(LD_LIBRARY_PATH=$dir loaded_blas)
  [ "$(dirname "$got")" = "$(realpath "$dir")" ] || { echo "other_blas: LD_LIBRARY_PATH=$dir still loads $got"; exit 1; }
  echo "== BLAS $got"
  for threads in 1 2; do
    echo "-- make_golden.py --check, $threads thread(s)"
    LD_LIBRARY_PATH=$dir OMP_NUM_THREADS=$threads OPENBLAS_NUM_THREADS=$threads \
      "$py" tests/reference/make_golden.py --check
  done
  for t in tests/reference/test_golden.py tests/reference/test_convert.py tests/reference/train/test_train.py; do
    echo "-- $t"
    LD_LIBRARY_PATH=$dir "$py" "$t" 2>&1 | tail -n 3
    [ "${PIPESTATUS[0]}" -eq 0 ] || { echo "other_blas: $t fails under $got"; exit 1; }
  done
  ran=$((ran + 1))
done
[ "$ran" -gt 0 ] || { echo "other_blas: only one BLAS is installed ($default); skipped"; exit 77; }
echo "other_blas: $ran other BLAS libraries passed"
