"""Writes the Rust client's reference data for the committed tiny model: deterministic inputs
and the outputs ONNX Runtime (Python) gives for them, as .npy files, and a small ONNX file
that breaks the contract in several ways.

    python -m hrmapnet.testdata --out testdata
"""

import argparse
import os

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper

from .config import get_config
from .model import INPUT_NAMES, OUTPUT_NAMES, example_inputs


def write_reference(model_path: str, out: str, seed: int = 5, valid_cells: int = 700):
    os.makedirs(out, exist_ok=True)
    inputs = example_inputs(get_config("tiny"), seed=seed, valid_cells=valid_cells)
    feeds = {n: t.numpy() for n, t in zip(INPUT_NAMES, inputs)}
    sess = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    outputs = dict(zip(OUTPUT_NAMES, sess.run(OUTPUT_NAMES, feeds)))
    for name, value in {**feeds, **outputs}.items():
        np.save(os.path.join(out, f"{name}.npy"), value)


def bad_contract_inputs():
    """Inputs that break the contract four ways: a wrong dtype (prior_pos int32), wrong dims
    (local_map 100 x 100, ego2img 3 cameras where images has 2), a missing input (prior_mask)
    and an extra one."""
    return [
        helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 2, 3, 64, 128]),
        helper.make_tensor_value_info("ego2img", TensorProto.FLOAT, [1, 3, 4, 4]),
        helper.make_tensor_value_info("local_map", TensorProto.FLOAT, [1, 3, 100, 100]),
        helper.make_tensor_value_info("prior_pos", TensorProto.INT32, [1, 5000]),
        helper.make_tensor_value_info("prior_label", TensorProto.FLOAT, [1, 5000, 3]),
        helper.make_tensor_value_info("extra", TensorProto.FLOAT, [1]),
    ]


def write_bad_model(path: str):
    """The inputs of `bad_contract_inputs` and outputs of the wrong shapes."""
    inputs = bad_contract_inputs()
    outputs = [
        helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 5000, 3]),
        helper.make_tensor_value_info("points", TensorProto.FLOAT, [1, 3, 100, 100]),
    ]
    nodes = [helper.make_node("Identity", ["prior_label"], ["scores"]), helper.make_node("Identity", ["local_map"], ["points"])]
    model = helper.make_model(helper.make_graph(nodes, "bad", inputs, outputs), opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 10
    onnx.checker.check_model(model)
    onnx.save(model, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "hrmapnet-tiny.onnx"))
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    write_reference(args.model, os.path.join(args.out, "tiny-io"))
    write_bad_model(os.path.join(args.out, "bad-contract.onnx"))


if __name__ == "__main__":
    main()
