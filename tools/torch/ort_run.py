"""Runs an ONNX model under onnxruntime on inputs from an .npz; writes the outputs to an .npz.

Run with the venv that has onnxruntime (no torch needed):
    python ort_run.py MODEL.onnx INPUTS.npz OUTPUTS.npz
"""
import sys

import numpy as np
import onnxruntime as ort


def main():
    model, inp, out = sys.argv[1:4]
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    data = np.load(inp)
    feeds = {i.name: data[i.name] for i in sess.get_inputs()}
    names = [o.name for o in sess.get_outputs()]
    res = sess.run(names, feeds)
    np.savez(out, **dict(zip(names, res)))
    print(f"ort {ort.__version__}: {model}: {len(names)} outputs")


if __name__ == "__main__":
    main()
