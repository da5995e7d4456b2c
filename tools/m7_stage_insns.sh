#!/usr/bin/env bash
# Instructions per stage of the `tiny` frame on the Cortex-M7 (QEMU mps2-an500, -icount
# shift=0, SysTick x 40 instructions), portable kernels vs the kernel table's pick (the DSP
# conv on thumbv7em), and instructions per conv MAC per stage. Builds the firmware twice
# (QUADBEV_FW_KERNELS=portable, then the default) with QUADBEV_FW_OP_TICKS=1 into
# target/firmware, runs both over the 4 frames of the case, and maps ops to stages and MACs
# with `quadbev inspect --json`. Instruction counts are not cycles (the M7 dual-issues;
# memory wait states differ by part).
#
#   tools/m7_stage_insns.sh [CASE_DIR]   # default target/firmware-case/tiny (written by
#                                        # `cargo test --release --test firmware_qemu -- --ignored`)
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
case_dir="$(realpath "${1:-target/firmware-case/tiny}")"
[ -f "$case_dir/blob.qbev" ] || { echo "no $case_dir/blob.qbev: run the firmware test first" >&2; exit 1; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cargo run -q --release -p quadbev-host --bin quadbev -- inspect --model "$case_dir/blob.qbev" --json >"$tmp/inspect.json"
for k in portable dsp; do
  (
    cd firmware
    if [ "$k" = portable ]; then export QUADBEV_FW_KERNELS=portable; fi
    QUADBEV_FW_OP_TICKS=1 QUADBEV_FW_CASE="$case_dir" CARGO_TARGET_DIR="$root/target/firmware" \
      cargo build -q --release --bin quadbev-fw
  )
  cp target/firmware/thumbv7em-none-eabihf/release/quadbev-fw "$tmp/fw-$k"
done
for k in portable dsp; do
  timeout 900 qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -display none -serial none \
    -monitor none -semihosting-config enable=on,target=native -icount shift=0 \
    -kernel "$tmp/fw-$k" </dev/null >"$tmp/run-$k.txt" &
done
wait
python3 - "$tmp" <<'PY'
import collections, json, sys
tmp = sys.argv[1]
d = json.load(open(f"{tmp}/inspect.json"))
ops, ts = d["ops"], d["tensors"]

def prod(v):
    r = 1
    for x in v:
        r *= x
    return r

def macs(o):
    if o["kind"] != "conv2d":
        return 0
    kh, kw = o["params"]["kernel"]
    cin = ts[o["inputs"][0]]["shape"][-1] // o["params"]["groups"]
    return prod(ts[o["outputs"][0]]["shape"]) * kh * kw * cin

def ticks(path):
    t = collections.Counter()
    frames = set()
    for line in open(f"{tmp}/run-{path}.txt"):
        if line.startswith("op_tick "):
            f = dict(x.split("=") for x in line.split()[1:])
            t[int(f["step"])] += int(f["ticks"])
            frames.add(f["frame"])
    return t, frames

tp, frames = ticks("portable")
td, _ = ticks("dsp")
runs = collections.Counter()
for line in open(f"{tmp}/run-dsp.txt"):
    if line.startswith("op_tick "):
        runs[int(dict(x.split("=") for x in line.split()[1:])["step"])] += 1
n = max(len(frames), 1)
rows = collections.OrderedDict()
for o in ops:
    s = o["stage"] or "-"
    r = rows.setdefault(s, [0, 0, 0, 0])
    i = o["index"]
    r[0] += tp[i] * 40 / n
    r[1] += td[i] * 40 / n
    r[2] += macs(o) * runs[i] / n
    if o["kind"] == "conv2d":
        r[3] += td[i] * 40 / n
tot = [sum(r[j] for r in rows.values()) for j in range(4)]
print(f"tiny on the Cortex-M7, per frame (mean of {n} frames; heads run round-robin), instructions")
print(f"{'stage':<12} {'portable':>14} {'dsp':>14} {'ratio':>6} {'conv MACs':>12} {'DSP conv insn/MAC':>17}")
for s, r in list(rows.items()) + [("total", tot)]:
    ratio = r[0] / r[1] if r[1] else 0
    per = f"{r[3] / r[2]:.2f}" if r[2] else "-"
    print(f"{s:<12} {r[0]:>14,.0f} {r[1]:>14,.0f} {ratio:>6.2f} {r[2]:>12,.0f} {per:>17}")
PY
