#!/usr/bin/env bash
# Creates the Python virtual environment the ONNX check (tests/onnx_reference.rs) runs
# tools/onnx_check.py with: .venv at the repository root, onnxruntime and numpy from PyPI.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/pip install --quiet onnxruntime==1.31.1 numpy==2.4.6
.venv/bin/python -c "import onnxruntime, numpy; print('onnxruntime', onnxruntime.__version__, 'numpy', numpy.__version__)"
