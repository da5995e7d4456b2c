#!/usr/bin/env bash
# Our int8 conv 3x3 64->64 on 1x64x128x128 against onnxruntime (PyPI, in a virtual environment
# this script makes under target/.venv-ort), one thread: our dispatch entry point against ORT int8
# QDQ, uint8 QDQ (QLinearConv) and f32, in one run, with the ratios against each.
#
#   tools/ort_conv_compare.sh [ROUNDS]     (default 3 rounds; best and spread are printed)
#
# The machine may be shared: each round measures ours and ORT back to back, best of 7 each.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
rounds="${1:-3}"
venv="$root/target/.venv-ort"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check onnxruntime==1.31.1 numpy==2.4.6 onnx==1.23.2
(cd "$root" && cargo build --quiet --release --example conv_gmacs)
exec "$venv/bin/python" "$root/tools/ort_conv_compare.py" \
    --ours "$root/target/release/examples/conv_gmacs" --rounds "$rounds" \
    --workdir "$root/target/ort-compare"
