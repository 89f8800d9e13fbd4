#!/usr/bin/env bash
# Installs the built tree into a temporary prefix, then builds and runs a consumer project
# that uses find_package(nemo CONFIG) and <nemo/nemo.hpp>. $1 = build dir, $2 = source dir.
set -euo pipefail
build=$1 src=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cmake --install "$build" --prefix "$tmp/prefix" >/dev/null
cmake -S "$src/tests/install" -B "$tmp/consumer" -DCMAKE_PREFIX_PATH="$tmp/prefix" \
  -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$tmp/consumer" >/dev/null
"$tmp/consumer/consumer" "$src/tests/golden/postnorm_posenc/model.safetensors" \
  "$src/weights/default/demo/templates/template_0.png"
[ -f "$tmp/prefix/include/nemo/nemo.hpp" ] && [ -n "$(find "$tmp/prefix" -name libnemo.a)" ]
echo "install: 1 passed, 0 failed"
