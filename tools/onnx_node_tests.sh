#!/usr/bin/env bash
# Writes the ONNX backend node tests (model.onnx + test_data_set_0/{input,output}_k.pb) of
# the ops the ONNX importer covers (quadbev-host/src/onnx/import/) into DIR
# (default target/onnx-node-tests), for quadbev-host/tests/onnx_conformance.rs:
#   bash tools/onnx_node_tests.sh [DIR]
#   QUADBEV_ONNX_NODE_TESTS=DIR cargo test -p quadbev-host --test onnx_conformance -- --nocapture
# Python: $PYTHON, else .venv-torch/bin/python, else .venv/bin/python: it needs the onnx package
# (1.23.2: tools/setup-venv.sh installs it and runs this; the expected-pass list of the test is
# that version's). About 9 MB, 544 cases (389 node tests + 155 of them converted to opset 18).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-$root/target/onnx-node-tests}"
py="${PYTHON:-}"
if [ -z "$py" ]; then
  for cand in "$root/.venv-torch/bin/python" "$root/.venv/bin/python"; do
    if [ -x "$cand" ]; then py="$cand"; break; fi
  done
fi
[ -n "$py" ] || { echo "no python with onnx: set PYTHON" >&2; exit 1; }
"$py" "$root/tools/onnx_node_tests.py" "$out"
