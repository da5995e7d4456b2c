#!/usr/bin/env bash
# Instructions per stage of the `tiny` frame on the firmware under QEMU (-icount shift=0),
# the kernel table's pick against the portable kernels, and instructions per conv MAC per
# stage. Each variant is built with QUADBEV_FW_OP_TICKS=1 (one `op_tick` line per op run);
# ops map to stages and MACs through `quadbev inspect --json`.
#
#   m7  (default): the Cortex-M7 of mps2-an500 (SysTick x 40 instructions); variants
#       portable (QUADBEV_FW_KERNELS=portable) and dsp (the DSP conv), into target/firmware.
#   a64: bare-metal aarch64-unknown-none on QEMU virt (generic timer x 16 instructions);
#       variants portable and neon (Armv8.0) on a Cortex-A53, dotprod (+dotprod) on a
#       Cortex-A76, into target/firmware-a64-stages.
#
# Instruction counts are not cycles (dual issue, NEON pipes and memory wait states differ
# by part).
#
#   tools/stage_insns.sh [m7|a64] [CASE_DIR]   # default case target/firmware-case/tiny
#                                              # (written by `cargo test --release --test
#                                              # firmware_qemu -- --ignored`)
#
# QUADBEV_FW_HEADS=all runs every head every frame (one frame then has every stage), and
# STAGE_TIMEOUT the seconds each QEMU run may take (default 900). The `paper` frame on the
# bare-metal Cortex-A (about 25 min here for the three runs side by side):
#
#   quadbev quantize --preset paper --out paper.qbev
#   quadbev firmware-case --model paper.qbev --frames 1 --out paper-case
#   QUADBEV_FW_HEADS=all STAGE_TIMEOUT=3600 tools/stage_insns.sh a64 paper-case
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
arch="${1:-m7}"
case_dir="$(realpath "${2:-target/firmware-case/tiny}")"
[ -f "$case_dir/blob.qbev" ] || { echo "no $case_dir/blob.qbev: run the firmware test first" >&2; exit 1; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cargo run -q --release -p quadbev-host --bin quadbev -- inspect --model "$case_dir/blob.qbev" --json >"$tmp/inspect.json"
case "$arch" in
  m7) variants="portable dsp"; per_tick=40 ;;
  a64) variants="portable neon dotprod"; per_tick=16 ;;
  *) echo "arch: m7 or a64, not $arch" >&2; exit 2 ;;
esac
for k in $variants; do
  (
    cd firmware
    unset QUADBEV_FW_KERNELS
    if [ "$k" = portable ]; then export QUADBEV_FW_KERNELS=portable; fi
    if [ "$arch" = m7 ]; then
      QUADBEV_FW_OP_TICKS=1 QUADBEV_FW_CASE="$case_dir" CARGO_TARGET_DIR="$root/target/firmware" \
        cargo build -q --release --bin quadbev-fw
      cp "$root/target/firmware/thumbv7em-none-eabihf/release/quadbev-fw" "$tmp/fw-$k"
    else
      # -strict-align as firmware/.cargo/config.toml (the image runs with the MMU on).
      flags="-C target-feature=-strict-align"
      if [ "$k" = dotprod ]; then flags="$flags,+dotprod"; fi
      QUADBEV_FW_OP_TICKS=1 QUADBEV_FW_CASE="$case_dir" CARGO_TARGET_DIR="$root/target/firmware-a64-stages-$k" \
        CARGO_TARGET_AARCH64_UNKNOWN_NONE_RUSTFLAGS="$flags" \
        cargo build -q --release --target aarch64-unknown-none --bin quadbev-fw
      cp "$root/target/firmware-a64-stages-$k/aarch64-unknown-none/release/quadbev-fw" "$tmp/fw-$k"
    fi
  )
done
for k in $variants; do
  if [ "$arch" = m7 ]; then
    machine=(qemu-system-arm -cpu cortex-m7 -machine mps2-an500)
  elif [ "$k" = dotprod ]; then
    machine=(qemu-system-aarch64 -M virt -cpu cortex-a76 -m 512M)
  else
    machine=(qemu-system-aarch64 -M virt -cpu cortex-a53 -m 512M)
  fi
  timeout "${STAGE_TIMEOUT:-900}" "${machine[@]}" -display none -serial none -monitor none \
    -semihosting-config enable=on,target=native -icount shift=0 \
    -kernel "$tmp/fw-$k" </dev/null >"$tmp/run-$k.txt" &
done
wait
heads="round-robin"
[ "${QUADBEV_FW_HEADS:-}" = all ] && heads="all every frame"
python3 - "$tmp" "$arch" "$per_tick" "$(basename "$case_dir")" "$heads" $variants <<'PY'
import collections, json, sys
tmp, arch, per_tick, case, heads = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
variants = sys.argv[6:]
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
    t, runs, frames = collections.Counter(), collections.Counter(), set()
    for line in open(f"{tmp}/run-{path}.txt"):
        if line.startswith("op_tick "):
            f = dict(x.split("=") for x in line.split()[1:])
            t[int(f["step"])] += int(f["ticks"])
            runs[int(f["step"])] += 1
            frames.add(f["frame"])
    return t, runs, frames

got = {k: ticks(k) for k in variants}
# Every variant's frame reports (the digests of every output) must be the same bytes.
reports = {k: [l.strip() for l in open(f"{tmp}/run-{k}.txt") if l.startswith("frame=")] for k in variants}
first = reports[variants[0]]
if not first or any(reports[k] != first for k in variants):
    sys.exit("the variants' frame reports differ (or a run reported no frame): " + ", ".join(f"{k}: {len(reports[k])} frames" for k in variants))
best = variants[-1]
n = max(len(got[best][2]), 1)
rows = collections.OrderedDict()
for o in ops:
    s = o["stage"] or "-"
    r = rows.setdefault(s, {"macs": 0.0, **{k: 0.0 for k in variants}, **{f"{k}_conv": 0.0 for k in variants}})
    i = o["index"]
    for k in variants:
        r[k] += got[k][0][i] * per_tick / n
        if o["kind"] == "conv2d":
            r[f"{k}_conv"] += got[k][0][i] * per_tick / n
    r["macs"] += macs(o) * got[best][1][i] / n
tot = {key: sum(r[key] for r in rows.values()) for key in next(iter(rows.values()))}
where = {"m7": "the Cortex-M7", "a64": "a bare-metal Cortex-A (A53; dotprod on an A76)"}[arch]
print(f"{case} on {where}, per frame (mean of {n} frames; heads {heads}), instructions")
head = f"{'stage':<12}" + "".join(f" {k:>14}" for k in variants) + f" {'ratio':>6} {'conv MACs':>12}" + "".join(f" {k + ' conv/MAC':>17}" for k in variants[1:])
print(head)
for s, r in list(rows.items()) + [("total", tot)]:
    ratio = r[variants[0]] / r[best] if r[best] else 0
    line = f"{s:<12}" + "".join(f" {r[k]:>14,.0f}" for k in variants) + f" {ratio:>6.2f} {r['macs']:>12,.0f}"
    for k in variants[1:]:
        per = f"{r[k + '_conv'] / r['macs']:.2f}" if r["macs"] else "-"
        line += f" {per:>17}"
    print(line)
print(f"frame reports (every output's digest) equal across {', '.join(variants)}: {len(first)} frames")
PY
