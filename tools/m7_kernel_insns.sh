#!/usr/bin/env bash
# Instructions per multiply-accumulate of the four conv shapes of issue 13 on every conv path
# of the thumbv7em build, under QEMU (Cortex-M7, mps2-an500), counted by the TCG plugin
# tools/qemu-insn-count.c: per call = (count with N calls - count with 0 calls) / N on one ELF
# (the selection is written into PSRAM by QEMU's loader device, so code placement is the
# same for both runs). Instruction counts are not cycles (the M7 dual-issues; memory wait
# states differ by part).
#
#   tools/m7_kernel_insns.sh [N]     # N calls per measurement, default 2
#
# Needs qemu-system-arm, gcc and the thumbv7em-none-eabihf target; builds
# firmware/kernels (bin kernel-bench) into target/firmware.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
calls="${1:-2}"
plugin="$root/target/qemu-insn-count.so"
mkdir -p "$root/target"
if [ ! -f "$plugin" ] || [ tools/qemu-insn-count.c -nt "$plugin" ]; then
  gcc -O2 -shared -fPIC -o "$plugin" tools/qemu-insn-count.c
fi
(cd firmware/kernels && CARGO_TARGET_DIR="$root/target/firmware" \
  cargo build --release --quiet --bin kernel-bench)
elf="$root/target/firmware/thumbv7em-none-eabihf/release/kernel-bench"

# count SHAPE PATH N -> "instructions|output line"
count() {
  local word=$(( $1 | ($2 << 8) )) out err code
  err="$(mktemp)"
  set +e
  out="$(timeout 300 qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -display none \
    -serial none -monitor none -semihosting-config enable=on,target=native \
    -plugin "$plugin" \
    -device loader,addr=0x60000000,data=$word,data-len=4 \
    -device loader,addr=0x60000004,data=$3,data-len=4 \
    -kernel "$elf" </dev/null 2>"$err")"
  code=$?
  set -e
  if [ "$code" -ne 0 ]; then
    echo "kernel-bench shape $1 path $2 exited $code: $out $(cat "$err")" >&2
    rm -f "$err"
    return 1
  fi
  local n
  n="$(sed -n 's/^qemu-insn-count: \([0-9]*\) instructions$/\1/p' "$err")"
  rm -f "$err"
  echo "$n|$out"
}

printf '%-30s %10s %-14s %14s %8s  %s\n' shape MACs path insns/call insn/MAC digest
for shape in 0 1 2 3; do
  path=0
  while true; do
    if ! base="$(count $shape $path 0 2>/dev/null)"; then break; fi
    full="$(count $shape $path "$calls")"
    n0="${base%%|*}"; n1="${full%%|*}"; line="${full#*|}"
    name="$(sed -n 's/.*shape=\([^ ]*\).*/\1/p' <<<"$line")"
    pname="$(sed -n 's/.*path=\([^ ]*\).*/\1/p' <<<"$line")"
    macs="$(sed -n 's/.*macs=\([0-9]*\).*/\1/p' <<<"$line")"
    digest="$(sed -n 's/.*digest=\([0-9a-f]*\).*/\1/p' <<<"$line")"
    per_call=$(( (n1 - n0) / calls ))
    printf '%-30s %10d %-14s %14d %8s  %s\n' "$name" "$macs" "$pname" "$per_call" \
      "$(awk -v a="$per_call" -v m="$macs" 'BEGIN { printf "%.2f", a / m }')" "$digest"
    path=$((path + 1))
  done
done
