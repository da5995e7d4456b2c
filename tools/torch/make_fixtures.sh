#!/usr/bin/env bash
# Makes the PyTorch-exported ONNX fixtures of the ONNX importer:
#   quadbev-host/tests/fixtures/onnx/tiny_torch.onnx   (tiny preset, synthetic weights seed 0)
#   quadbev-host/tests/fixtures/onnx/other_torch.onnx  (tools/torch/configs/other.toml, seed 1,
#                                                       named by configs/other_heads.toml)
# For each: the Rust reference export (`quadbev export-onnx`), the PyTorch module loaded from it,
# checked against onnxruntime on the reference, exported with torch.onnx.export, checked again.
#
# Env: QUADBEV   the quadbev CLI (default: `quadbev` on PATH, else
#                `cargo run --release -p quadbev-host --bin quadbev --`)
#      TORCH_PY  python with torch + onnx   (default .venv-torch/bin/python at the repository root)
#      ORT_PYTHON python with onnxruntime   (default .venv/bin/python at the repository root)
#      WORK      scratch dir for the reference exports and .npz files (default: mktemp -d)
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
TORCH_PY="${TORCH_PY:-$root/.venv-torch/bin/python}"
export ORT_PYTHON="${ORT_PYTHON:-$root/.venv/bin/python}"
if [[ -n "${QUADBEV:-}" ]]; then
    read -r -a qb <<<"$QUADBEV"
elif command -v quadbev >/dev/null; then
    qb=(quadbev)
else
    qb=(cargo run --release --manifest-path "$root/Cargo.toml" -p quadbev-host --bin quadbev --)
fi
WORK="${WORK:-$(mktemp -d)}"
mkdir -p "$WORK"
out="$root/quadbev-host/tests/fixtures/onnx"
mkdir -p "$out"

"${qb[@]}" export-onnx --preset tiny --seed 0 --out "$WORK/tiny_ref.onnx"
"$TORCH_PY" "$here/export.py" --reference "$WORK/tiny_ref.onnx" --config tiny \
    --out "$out/tiny_torch.onnx" --workdir "$WORK/tiny" "$@"

"${qb[@]}" export-onnx --config "$here/configs/other.toml" --seed 1 --out "$WORK/other_ref.onnx"
"$TORCH_PY" "$here/export.py" --reference "$WORK/other_ref.onnx" --config "$here/configs/other.toml" \
    --heads "$here/configs/other_heads.toml" --out "$out/other_torch.onnx" --workdir "$WORK/other" "$@"

ls -l "$out"/tiny_torch.onnx "$out"/other_torch.onnx
