#!/usr/bin/env bash
# Coverage-guided fuzzing of the engine with libFuzzer, on stable Rust (no cargo-fuzz, no
# nightly): the targets of the `quadbev-fuzz` crate (fuzz/), built with the LLVM
# sanitizer-coverage passes that stable rustc reaches through -C passes / -C llvm-args, plus
# debug assertions and overflow checks (an overflow is a finding).
#
#   bash tools/fuzz.sh                      # every target, 60 s each
#   bash tools/fuzz.sh --seconds 20 --seed 1   # CI's bounded run (a fixed seed: reproducible)
#   bash tools/fuzz.sh --runs 10000000 blob_run decoders   # the long run: N executions each
#   bash tools/fuzz.sh --runs 10000000 --jobs 2 blob_run   # the same over 2 worker processes
#
# --jobs N (N > 1) runs libFuzzer's fork mode: N worker processes fuzz the one corpus and the
# parent counts their executions against --runs / --seconds (no peak RSS is reported then; each
# worker has the same -rss_limit_mb).
#
# Each target starts from its committed seeds (fuzz/corpus/<target>/) plus what earlier runs
# on this machine found (target/fuzz/corpus/<target>/). Any crash, panic, timeout (-timeout=10)
# or out-of-memory (-rss_limit_mb=2048) fails the script; the input is left in
# target/fuzz/artifacts/<target>/: copy it to fuzz/regressions/<target>/ and fix the cause
# (tests/replay.rs runs every regression input). Prints a table and writes
# target/fuzz/report.json (executions, executions per second, coverage, peak RSS per target).
set -euo pipefail
cd "$(dirname "$0")/.."

seconds=60
runs=""
seed=""
jobs=1
targets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) seconds="$2"; shift 2 ;;
    --runs) runs="$2"; shift 2 ;;
    --seed) seed="$2"; shift 2 ;;
    --jobs) jobs="$2"; shift 2 ;;
    -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
    -*) echo "fuzz.sh: unknown option $1" >&2; exit 2 ;;
    *) targets+=("$1"); shift ;;
  esac
done
all=(blob_run host_model decoders memory_plan config_rig safetensors onnx_import)
[ ${#targets[@]} -gt 0 ] || targets=("${all[@]}")
case "$jobs" in ''|*[!0-9]*|0) echo "fuzz.sh: --jobs wants a count >= 1, got '$jobs'" >&2; exit 2 ;; esac
for t in "${targets[@]}"; do
  [ -d "fuzz/corpus/$t" ] || { echo "fuzz.sh: no target $t (known: ${all[*]})" >&2; exit 2; }
done

host="$(rustc -vV | sed -n 's/^host: //p')"
out="target/fuzz"
export CARGO_TARGET_DIR="$out/build"
# --target keeps build scripts and proc macros uninstrumented.
RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks" \
  cargo build --release -p quadbev-fuzz --features libfuzzer --target "$host" \
  $(printf -- '--bin %s ' "${targets[@]}")

mkdir -p "$out"
rows=()
status=0
for t in "${targets[@]}"; do
  corpus="$out/corpus/$t"
  artifacts="$out/artifacts/$t"
  log="$out/$t.log"
  mkdir -p "$corpus" "$artifacts"
  limit=(-max_total_time="$seconds")
  [ -n "$runs" ] && limit=(-runs="$runs")
  [ -n "$seed" ] && limit+=(-seed="$seed")
  [ "$jobs" -gt 1 ] && limit+=(-fork="$jobs")
  echo "=== $t ($([ -n "$runs" ] && echo "$runs runs" || echo "$seconds s"), $jobs process(es))"
  set +e
  "$CARGO_TARGET_DIR/$host/release/$t" "$corpus" "fuzz/corpus/$t" "${limit[@]}" \
    -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 -print_pcs=0 \
    -artifact_prefix="$artifacts/" >"$log" 2>&1
  rc=$?
  set -e
  if [ "$jobs" -gt 1 ]; then
    # Fork mode: the parent's pulse lines "#EXECS: cov: C ft: F corp: N exec/s: R ... time: Ts".
    grep -E '^#[0-9]+: cov:|^INFO: (fuzzed|exiting)' "$log" | tail -n 4 || true
    last=$(grep -E '^#[0-9]+: cov:' "$log" | tail -n 1 || true)
    execs=$(sed -n 's/^#\([0-9]*\):.*/\1/p' <<<"$last")
    secs=$(sed -n 's/.* time: \([0-9]*\)s.*/\1/p' <<<"$last")
    rate=0
    [ -n "$execs" ] && [ "${secs:-0}" -gt 0 ] && rate=$((execs / secs))
    rss=null
  else
    grep -E '^#[0-9]+\s+(pulse|DONE)|^stat::' "$log" | tail -n 6 || true
    execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -n 1)
    rss=$(sed -n 's/^stat::peak_rss_mb: *//p' "$log" | tail -n 1)
  fi
  cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -n 1 | grep -oE '[0-9]+' || true)
  corp=$(find "$corpus" -type f | wc -l)
  if [ "$rc" -ne 0 ]; then
    status=1
    echo "FAILED: $t exited $rc; the input is in $artifacts/ (log: $log)" >&2
    grep -E 'panicked|ERROR|SUMMARY|Test unit written' "$log" | head -n 8 >&2 || true
  fi
  rows+=("$t ${execs:-0} ${rate:-0} ${cov:-0} $corp ${rss:-0} $rc")
done

printf '\n%-12s %12s %9s %7s %8s %8s %s\n' target executions exec/s cov corpus rss_mb result
printf '%s\n' "${rows[@]}" | while read -r t e r c n m rc; do
  printf '%-12s %12s %9s %7s %8s %8s %s\n' "$t" "$e" "$r" "$c" "$n" "$m" "$([ "$rc" = 0 ] && echo ok || echo "FAILED ($rc)")"
done
cpu="$(sed -n 's/^model name\s*: //p' /proc/cpuinfo | head -n 1)"
{
  printf '{\n  "cpu": "%s",\n  "seconds_per_target": %s,\n  "runs_per_target": %s,\n  "jobs": %s,\n  "targets": [\n' \
    "$cpu" "$([ -n "$runs" ] && echo null || echo "$seconds")" "${runs:-null}" "$jobs"
  i=0
  for row in "${rows[@]}"; do
    read -r t e r c n m rc <<<"$row"
    [ $i -gt 0 ] && printf ',\n'
    printf '    {"name": "%s", "executions": %s, "exec_per_sec": %s, "coverage": %s, "corpus": %s, "peak_rss_mb": %s, "exit_code": %s}' \
      "$t" "$e" "$r" "$c" "$n" "$m" "$rc"
    i=$((i + 1))
  done
  printf '\n  ]\n}\n'
} >"$out/report.json"
echo "report: $out/report.json (CPU: $cpu)"
exit $status
