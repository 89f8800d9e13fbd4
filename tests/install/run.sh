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
# The installed nemo finds its video module where install() put it (lib/nemo): a junk video
# gets FFmpeg's verdict, not "cannot load nemo's video module".
if [ -f "$build/libnemo_videoio.so" ]; then
  printf 'not a video' > "$tmp/junk.mp4"
  "$tmp/prefix/bin/nemo" track --video "$tmp/junk.mp4" --nemo x.nemo --intrinsics 1,1,1,1 \
    --out "$tmp/t.jsonl" 2> "$tmp/err" && exit 1
  grep -q "cannot open as a video" "$tmp/err" || { cat "$tmp/err" >&2; exit 1; }
fi
echo "install: 1 passed, 0 failed"
