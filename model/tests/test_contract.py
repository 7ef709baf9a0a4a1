"""Shapes and the contract for both configs, in PyTorch and in the exported files."""

import os

import numpy as np
import pytest
import torch

from hrmapnet.contract import check_contract
from hrmapnet.export import build_model, export, parity
from hrmapnet.model import example_inputs

MODEL_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_forward_shapes_and_ranges(model):
    cfg = model.cfg
    with torch.no_grad():
        scores, points = model(*example_inputs(cfg))
    assert scores.shape == (1, cfg.num_instances, 3) and scores.dtype == torch.float32
    assert points.shape == (1, cfg.num_instances, 20, 2) and points.dtype == torch.float32
    assert ((scores >= 0) & (scores <= 1)).all()
    # Points are inside the window: x in [-30, 30], y in [-15, 15].
    assert (points[..., 0].abs() <= 30).all() and (points[..., 1].abs() <= 15).all()


def test_export_satisfies_the_contract_and_matches_pytorch(model, tmp_path):
    path = str(tmp_path / f"{model.cfg.name}.onnx")
    export(model, path)
    assert check_contract(path) == []
    diff = parity(model, path)
    assert max(diff.values()) <= 1e-4, diff


def test_the_committed_tiny_model_is_the_seeded_export():
    path = os.path.join(MODEL_DIR, "hrmapnet-tiny.onnx")
    assert os.path.getsize(path) < 20e6
    assert check_contract(path) == []
    diff = parity(build_model("tiny", seed=0), path)
    assert max(diff.values()) <= 1e-4, diff


def test_contract_violations_are_all_reported(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    from hrmapnet.testdata import bad_contract_inputs

    # A model with a wrong dtype, a wrong dim, a missing input and an extra one; valid outputs.
    inputs = bad_contract_inputs()
    outputs = [
        helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, 50, 3]),
        helper.make_tensor_value_info("points", TensorProto.FLOAT, [1, 50, 20, 2]),
    ]
    nodes = [
        helper.make_node("ConstantOfShape", [], ["scores"]),
        helper.make_node("ConstantOfShape", [], ["points"]),
    ]
    graph = helper.make_graph(nodes, "bad", inputs, outputs)
    path = str(tmp_path / "bad.onnx")
    onnx.save(helper.make_model(graph), path)
    problems = check_contract(path)
    joined = "\n".join(problems)
    assert "missing input 'prior_mask'" in joined
    assert "unexpected input 'extra'" in joined
    assert "input 'prior_pos': dtype INT32, expected INT64" in joined
    assert "input 'local_map': dim 2 is 100, expected 200" in joined
    assert "input 'ego2img': dim 1 (N_cam) is 3, elsewhere 2" in joined
    assert len(problems) == 5, problems


@pytest.mark.parametrize("bad", ["nope"])
def test_unknown_config_is_refused(bad):
    from hrmapnet.config import get_config

    with pytest.raises(ValueError, match="unknown config"):
        get_config(bad)


def test_the_rust_reference_data_is_the_committed_model_s():
    """model/testdata (read by the Rust client's tests) holds this model's outputs."""
    import numpy as np
    import onnxruntime as ort

    from hrmapnet.model import INPUT_NAMES, OUTPUT_NAMES

    d = os.path.join(MODEL_DIR, "testdata", "tiny-io")
    feeds = {n: np.load(os.path.join(d, f"{n}.npy")) for n in INPUT_NAMES}
    sess = ort.InferenceSession(os.path.join(MODEL_DIR, "hrmapnet-tiny.onnx"), providers=["CPUExecutionProvider"])
    for name, got in zip(OUTPUT_NAMES, sess.run(OUTPUT_NAMES, feeds)):
        assert np.abs(got - np.load(os.path.join(d, f"{name}.npy"))).max() <= 1e-6
    assert int(feeds["prior_mask"].sum()) == 700
