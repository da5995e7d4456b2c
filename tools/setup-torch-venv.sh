#!/usr/bin/env bash
# Creates the PyTorch environment the ONNX fixtures are made with (tools/torch/): .venv-torch at
# the repository root (ignored; about 3 GB from PyPI), with torch, onnx, onnxscript (the
# torch.onnx exporter's), numpy and safetensors. Nothing in the default test run needs it: the
# fixtures it makes are committed.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv-torch
.venv-torch/bin/pip install --quiet torch==2.15.0 onnx==1.23.2 onnxscript==0.7.2 numpy==2.4.6 safetensors
.venv-torch/bin/python -c "import torch, onnx; print('torch', torch.__version__, 'onnx', onnx.__version__)"
