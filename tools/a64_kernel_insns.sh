#!/usr/bin/env bash
# Instructions per multiply-accumulate of conv shapes on every conv path of the aarch64 build
# (portable, aarch64_neon = Armv8.0 NEON, aarch64_dotprod = Armv8.2 sdot), under QEMU user
# mode (qemu-aarch64 -cpu cortex-a76, which has the dot product), counted by the TCG plugin
# tools/qemu-insn-count.c: per call = (count with N calls - count with 0 calls) / N on one
# binary (tools/a64-bench, the selection on its command line, so code placement is the same
# for both runs). Shapes: the four of issue 13 (a-d) and e, conv 3x3 64 -> 64 at 128x128
# (stride 1, pad 1, per-channel requantization, input zero point -9), the Cortex-A target.
# Instruction counts are not cycles: a Cortex-A76 issues several NEON instructions per cycle,
# an A53 fewer, and memory stalls do not show.
#
#   tools/a64_kernel_insns.sh [N]     # N calls per measurement, default 2 (1 for shape e)
#
# Needs qemu-user, gcc (the plugin), gcc-aarch64-linux-gnu and the rustup target
# aarch64-unknown-linux-gnu; builds tools/a64-bench into target/a64-bench.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
calls="${1:-2}"
cpu=cortex-a76
plugin="$root/target/qemu-insn-count.so"
mkdir -p "$root/target"
if [ ! -f "$plugin" ] || [ tools/qemu-insn-count.c -nt "$plugin" ]; then
  gcc -O2 -shared -fPIC -o "$plugin" tools/qemu-insn-count.c
fi
(cd tools/a64-bench && CARGO_TARGET_DIR="$root/target/a64-bench" \
  CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc \
  cargo build --release --quiet --target aarch64-unknown-linux-gnu)
bin="$root/target/a64-bench/aarch64-unknown-linux-gnu/release/a64-bench"

# count SHAPE PATH N -> "instructions|output line"; exit 3: the path does not run here.
count() {
  local out err code
  err="$(mktemp)"
  set +e
  out="$(timeout 900 qemu-aarch64 -cpu "$cpu" -L /usr/aarch64-linux-gnu -plugin "$plugin" \
    "$bin" "$1" "$2" "$3" </dev/null 2>"$err")"
  code=$?
  set -e
  if [ "$code" -ne 0 ]; then
    echo "a64-bench shape $1 path $2 exited $code: $out $(cat "$err")" >&2
    rm -f "$err"
    return "$code"
  fi
  local n
  n="$(sed -n 's/^qemu-insn-count: \([0-9]*\) instructions$/\1/p' "$err")"
  rm -f "$err"
  echo "$n|$out"
}

echo "qemu-aarch64 -cpu $cpu, executed instructions (not cycles) per call / MACs per call"
printf '%-30s %10s %-16s %14s %8s %8s  %s\n' shape MACs path insns/call insn/MAC MAC/insn \
  digest
for shape in 0 1 2 3 4; do
  n="$calls"
  [ "$shape" -eq 4 ] && n=1
  for path in 0 1 2; do
    base="$(count $shape $path 0)" || { [ $? -eq 3 ] && continue; exit 1; }
    full="$(count $shape $path "$n")"
    n0="${base%%|*}"; n1="${full%%|*}"; line="${full#*|}"
    name="$(sed -n 's/.*shape=\([^ ]*\).*/\1/p' <<<"$line")"
    pname="$(sed -n 's/.*path=\([^ ]*\).*/\1/p' <<<"$line")"
    macs="$(sed -n 's/.*macs=\([0-9]*\).*/\1/p' <<<"$line")"
    digest="$(sed -n 's/.*digest=\([0-9a-f]*\).*/\1/p' <<<"$line")"
    per_call=$(( (n1 - n0) / n ))
    printf '%-30s %10d %-16s %14d %8s %8s  %s\n' "$name" "$macs" "$pname" "$per_call" \
      "$(awk -v a="$per_call" -v m="$macs" 'BEGIN { printf "%.3f", a / m }')" \
      "$(awk -v a="$per_call" -v m="$macs" 'BEGIN { printf "%.2f", m / a }')" "$digest"
  done
done
echo "targets on e: aarch64_dotprod <= 0.125 insn/MAC (>= 8 MAC/insn), aarch64_neon <= 0.333 (>= 3)"
