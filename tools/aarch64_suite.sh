#!/usr/bin/env bash
# The shared kernel suite (quadbev-core/tests/suite) and the row-range test of the engine's
# workers (quadbev-core/tests/threads.rs) built for aarch64-unknown-linux-gnu and run under
# QEMU user mode twice: -cpu cortex-a53 (Armv8.0: the NEON conv runs, the dot product path
# reports itself skipped) and -cpu cortex-a76 (Armv8.2 with FEAT_DotProd: both run). Every
# path of Target::Aarch64 against the reference kernels, bit for bit.
#
#   tools/aarch64_suite.sh [CASES]    # proptest cases per kernel, default 300 (host: 1000)
#
# Needs qemu-user (qemu-aarch64), gcc-aarch64-linux-gnu (linker and the target's libc) and
# the rustup target aarch64-unknown-linux-gnu.
set -euo pipefail
cd "$(dirname "$0")/.."
export QUADBEV_SUITE_CASES="${1:-300}"
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
sysroot=/usr/aarch64-linux-gnu
# `threads` (implies `std`) adds the row-range test of the engine's workers (tests/threads.rs):
# every aarch64 conv path split into row ranges against the reference.
build=(cargo test -p quadbev-core --test suite --test threads --target aarch64-unknown-linux-gnu
  --features quadbev-core/threads)
"${build[@]}" --no-run
for cpu in cortex-a53 cortex-a76; do
  printf '\n=== kernel suite, qemu-aarch64 -cpu %s, %s cases per kernel\n' "$cpu" \
    "$QUADBEV_SUITE_CASES"
  log="$(mktemp)"
  CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -cpu $cpu -L $sysroot" \
    "${build[@]}" 2>&1 | tee "$log"
  # The dot product path must run on the A76 and be reported skipped on the A53.
  if [ "$cpu" = cortex-a53 ]; then
    grep -q 'path/aarch64_dotprod: skipped: CPU lacks Armv8.2 dot product' "$log"
  else
    if grep -q 'aarch64_dotprod: skipped' "$log"; then
      echo "cortex-a76: the dot product path was skipped" >&2
      exit 1
    fi
  fi
  rm -f "$log"
done
