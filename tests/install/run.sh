#!/usr/bin/env bash
# Installs the built tree into a temporary prefix and checks what a user gets there: only the
# public headers; a C consumer (gcc -std=c11) and a C++ one, each built against the install
# with find_package(nemo CONFIG) and with pkg-config, run encode -> decode -> pose on the
# bundled model and must write the installed command's files byte for byte (NeMO, decoder
# outputs) and report its pose. $1 = build dir, $2 = source dir.
set -euo pipefail
build=$1 src=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
prefix=$tmp/prefix
cmake --install "$build" --prefix "$prefix" >/dev/null
passed=0
ok() { passed=$((passed + 1)); }
die() { echo "install: FAIL: $*" >&2; exit 1; }

# Installed: the two public headers, the library, the CMake package, nemo.pc, nemo-cpp.
headers=$(cd "$prefix/include" && find . -type f | sort | tr '\n' ' ')
[ "$headers" = "./nemo/nemo.h ./nemo/nemo.hpp " ] || die "installed headers: $headers"
[ -n "$(find "$prefix" -name libnemo.a)" ] || die "no libnemo.a"
[ -x "$prefix/bin/nemo-cpp" ] && [ ! -e "$prefix/bin/nemo" ] || die "the command is not bin/nemo-cpp"
pc=$(dirname "$(find "$prefix" -name nemo.pc)")
ok

# The CLI's files, the reference for every consumer.
weights=$src/weights/default/model.safetensors
data=$src/weights/default/demo
read -r K BOX < <(/usr/bin/python3 -c 'import json,sys; m=json.load(open(sys.argv[1]));
print(",".join(map(str, m["intrinsics"])), ",".join(map(str, m["box"])))' "$data/scene.json")
templates=("$data"/templates/template_{0,1,2}.png)
query_files=("$data/templates/template_4.png" "$data/scene.png")
queries=$(IFS=,; echo "${query_files[*]}")
cli=$tmp/cli
mkdir -p "$cli"
nemo=$prefix/bin/nemo-cpp
# --resize model: the consumers hand the files' own pixels to the API, which applies the
# model's tensor transform (as the official Model does to tensors); the command's default
# file path (Pillow's 8-bit stretch to S x S) is not in the public API.
"$nemo" encode --quiet --threads 2 --weights "$weights" --num-points 300 --seed 0 \
  --resize model --out "$cli/object.nemo" "${templates[@]}"
"$nemo" decode --quiet --threads 2 --weights "$weights" --nemo "$cli/object.nemo" \
  --resize model --out-dir "$cli" --no-pictures "${query_files[@]}"
"$nemo" pose --quiet --outputs "$cli/outputs.safetensors" --row 1 --intrinsics "$K" \
  --box "$BOX" --json "$cli/pose.json"

# Runs consumer $1 (a program), compares its files and pose with the CLI's.
check() {
  local name=$1 exe=$2 out=$tmp/$1
  mkdir -p "$out"
  "$exe" "$weights" "$out" 300 "$K" "$BOX" 1 "$queries" "${templates[@]}" > "$out/pose.json" ||
    die "$name failed"
  cmp "$out/object.nemo" "$cli/object.nemo" || die "$name: object.nemo differs from the CLI's"
  cmp "$out/outputs.safetensors" "$cli/outputs.safetensors" ||
    die "$name: outputs.safetensors differs from the CLI's"
  /usr/bin/python3 - "$out/pose.json" "$cli/pose.json" <<'EOF' || die "$name: pose differs from the CLI's"
import json, sys
mine, cli = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))["poses"][0]
for key in ("ok", "valid_points", "inlier_ratio"):
    assert mine[key] == cli[key], (key, mine[key], cli[key])
assert mine["reason"] == cli.get("reason", ""), (mine["reason"], cli.get("reason"))
assert mine["T"] == [v for row in cli["T"] for v in row], (mine["T"], cli["T"])
EOF
  ok
}

# find_package(nemo CONFIG)
cmake -S "$src/tests/install/c" -B "$tmp/c-cmake" -DCMAKE_PREFIX_PATH="$prefix" \
  -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$tmp/c-cmake" >/dev/null
check c-cmake "$tmp/c-cmake/consumer_c"
cmake -S "$src/tests/install" -B "$tmp/cpp-cmake" -DCMAKE_PREFIX_PATH="$prefix" \
  -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$tmp/cpp-cmake" >/dev/null
check cpp-cmake "$tmp/cpp-cmake/consumer_cpp"

# pkg-config: the C program compiled and linked by gcc alone.
export PKG_CONFIG_PATH=$pc
gcc -std=c11 -Wall -Wextra -pedantic -Werror -O2 "$src/tests/install/c/consumer.c" \
  $(pkg-config --cflags --libs nemo) -o "$tmp/consumer_c_pc"
check c-pkg-config "$tmp/consumer_c_pc"
g++ -std=c++20 -Wall -Wextra -O2 "$src/tests/install/consumer.cpp" \
  $(pkg-config --cflags --libs nemo) -o "$tmp/consumer_cpp_pc"
check cpp-pkg-config "$tmp/consumer_cpp_pc"

# The installed command finds its video module where install() put it (lib/nemo): a junk
# video gets FFmpeg's verdict, not "cannot load nemo's video module".
if [ -f "$build/libnemo_videoio.so" ]; then
  printf 'not a video' > "$tmp/junk.mp4"
  "$nemo" track --video "$tmp/junk.mp4" --nemo x.nemo --intrinsics 1,1,1,1 \
    --out "$tmp/t.jsonl" 2> "$tmp/err" && exit 1
  grep -q "cannot open as a video" "$tmp/err" || { cat "$tmp/err" >&2; exit 1; }
  ok
fi
echo "install: $passed passed, 0 failed"
