#!/usr/bin/env bash
# The whole model against onnxruntime (PyPI, pinned, in a virtual environment this script makes
# under target/.venv-ort): a preset exported to ONNX, onnxruntime f32 and its int8 static
# quantization, and this engine's INT8 frame, each at 1 thread and at all threads, interleaved
# rounds; seconds per frame and the ratios (tools/ort_model_compare.py).
#
#   tools/ort_model_compare.sh [--preset tiny|paper] [--rounds R] [--frames F] [--threads 1,all]
#                              [--heads all|round-robin] [--onnx FILE]
#
# The report is also written to target/ort-model-compare/<preset>.json.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/target/.venv-ort"
preset=tiny
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
    [ "${args[$i]}" = "--preset" ] && preset="${args[$((i + 1))]:-tiny}"
done
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    onnxruntime==1.31.1 numpy==2.4.6 onnx==1.23.2
(cd "$root" && cargo build --quiet --release -p quadbev-host --bin quadbev \
    && cargo build --quiet --release --example model_frames)
work="$root/target/ort-model-compare"
mkdir -p "$work"
exec "$venv/bin/python" "$root/tools/ort_model_compare.py" \
    --quadbev "$root/target/release/quadbev" --ours "$root/target/release/examples/model_frames" \
    --workdir "$work" --json "$work/$preset.json" "$@"
