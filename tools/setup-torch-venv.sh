#!/usr/bin/env bash
# Creates the PyTorch environment of the training package (train/) and of the ONNX fixtures
# (tools/torch/): .venv-torch at the repository root (ignored; about 5 GB from PyPI, the CUDA
# libraries included: PyPI's Linux torch wheel will not import without them), with torch,
# numpy, safetensors, onnx, onnxscript (the torch.onnx exporter's) and matplotlib (the loss
# curves). The default test run does not need it; the ignored tests of tests/torch_train.rs do
# (.ci/run installs it). An existing venv with the pinned versions is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
pins=(torch==2.15.0 numpy==2.4.6 safetensors==0.8.0 onnx==1.23.2 onnxscript==0.7.2 matplotlib==3.11.2)
if [[ -x .venv-torch/bin/python ]] && .venv-torch/bin/python -c "
import importlib.metadata as m, sys
want = dict(p.split('==') for p in sys.argv[1:])
sys.exit(any(m.version(k) != v for k, v in want.items()))" "${pins[@]}" 2>/dev/null; then
  echo "keeping .venv-torch (${pins[*]})"
else
  python3 -m venv .venv-torch
  .venv-torch/bin/pip install --quiet "${pins[@]}"
fi
.venv-torch/bin/python -c "import torch, onnx, safetensors; print('torch', torch.__version__, 'onnx', onnx.__version__)"
