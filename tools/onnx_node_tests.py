"""Writes the ONNX backend node tests of the ops the QuadBEV importer covers.

The installed onnx wheel ships the node-case generators (onnx/backend/test/case/node/*.py)
but not their data, and its `python -m onnx.backend.test.cmd_tools generate-data` only
collects the `real` and `simple` model cases (its generate_data never calls
onnx.backend.test.case.node.collect_testcases). This helper collects the node cases
itself -- with `expect` wrapped to keep only the ops below -- and writes them in the layout
of onnx/backend/test/data/node: <out>/<test_name>/model.onnx and
<out>/<test_name>/test_data_set_0/{input,output}_<k>.pb.

The node tests are made at each op's latest since_version (19 to 28 for most ops here); the
importer reads opsets 13 to 18. So each case of a newer opset is also written converted down to
opset 18 by onnx's own version converter (onnx.version_converter.convert_version, then
onnx.checker.check_model), as <test_name>_opset18 with the same data, when the converter can
(it refuses where an adapter is missing or a type or attribute does not exist at 18).

Usage: python tools/onnx_node_tests.py OUT_DIR
"""

from __future__ import annotations

import os
import shutil
import sys

import numpy as np

import onnx
import onnx.backend.test.case.node as node_test
from onnx import TensorProto, numpy_helper, version_converter

IMPORTER_MAX_OPSET = 18

OPS = {
    "Conv", "ConvTranspose", "BatchNormalization", "Relu", "LeakyRelu", "Sigmoid",
    "Softplus", "Add", "Mul", "Concat", "MaxPool", "AveragePool", "GlobalAveragePool",
    "Resize", "GridSample", "Softmax", "Reshape", "Identity", "Shape", "Gather",
    "GatherND", "Unsqueeze", "Squeeze", "Transpose", "Cast", "Constant",
    "ConstantOfShape", "Slice", "Flatten", "ScatterND", "MatMul", "Where", "Greater",
    "Sub", "Div", "HardSigmoid", "HardSwish", "Gemm", "Split",
}


def main() -> None:
    out = sys.argv[1] if len(sys.argv) > 1 else "target/onnx-node-tests"
    original = node_test.expect

    def expect(node_op, inputs, outputs, name, **kwargs):
        if node_op.op_type in OPS and node_op.domain in ("", "ai.onnx"):
            original(node_op, inputs, outputs, name, **kwargs)

    # The op modules do `from onnx.backend.test.case.node import expect` when imported,
    # which collect_testcases does next: they bind the wrapper.
    node_test.expect = expect
    cases = node_test.collect_testcases()
    if os.path.exists(out):
        shutil.rmtree(out)
    os.makedirs(out)
    written = converted = 0
    for case in cases:
        variants = [(case.name, case.model)]
        opset = max(
            (o.version for o in case.model.opset_import if o.domain in ("", "ai.onnx")),
            default=0,
        )
        if opset > IMPORTER_MAX_OPSET:
            try:
                down = version_converter.convert_version(case.model, IMPORTER_MAX_OPSET)
                onnx.checker.check_model(down)
                variants.append((f"{case.name}_opset{IMPORTER_MAX_OPSET}", down))
                converted += 1
            except Exception:  # noqa: BLE001 - no adapter, or not valid at opset 18
                pass
        for name, model in variants:
            write_case(out, name, model, case.data_sets)
            written += 1
    print(
        f"onnx {onnx.__version__}: wrote {len(cases)} node test cases "
        f"and {converted} opset-{IMPORTER_MAX_OPSET} conversions ({written}) to {out}"
    )


def write_case(out, name, model, data_sets) -> None:
    case_dir = os.path.join(out, name)
    os.makedirs(case_dir)
    with open(os.path.join(case_dir, "model.onnx"), "wb") as f:
        f.write(model.SerializeToString())
    for i, (inputs, outputs) in enumerate(data_sets):
        data_dir = os.path.join(case_dir, f"test_data_set_{i}")
        os.makedirs(data_dir)
        for kind, values, infos in (
            ("input", inputs, model.graph.input),
            ("output", outputs, model.graph.output),
        ):
            for j, value in enumerate(values):
                info = infos[j]
                if info.type.HasField("sequence_type"):
                    proto = numpy_helper.from_list(value, info.name)
                elif info.type.HasField("optional_type"):
                    proto = numpy_helper.from_optional(value, info.name)
                elif isinstance(value, TensorProto):
                    proto = value
                else:
                    proto = numpy_helper.from_array(np.asarray(value), info.name)
                with open(os.path.join(data_dir, f"{kind}_{j}.pb"), "wb") as f:
                    f.write(proto.SerializeToString())


if __name__ == "__main__":
    main()
