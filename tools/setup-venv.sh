#!/usr/bin/env bash
# Creates the Python virtual environment the ONNX check (tests/onnx_reference.rs) runs
# tools/onnx_check.py with: .venv at the repository root, onnxruntime, numpy and onnx from PyPI;
# then writes the ONNX backend node tests of the importer's ops with onnx's own generators
# (tools/onnx_node_tests.sh, about 9 MB in target/onnx-node-tests, for
# quadbev-host/tests/onnx_conformance.rs).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/pip install --quiet onnxruntime==1.31.1 numpy==2.4.6 onnx==1.23.2
.venv/bin/python -c "import onnxruntime, numpy, onnx; print('onnxruntime', onnxruntime.__version__, 'numpy', numpy.__version__, 'onnx', onnx.__version__)"
PYTHON=.venv/bin/python bash tools/onnx_node_tests.sh target/onnx-node-tests
