"""The inference-time ablations (``hrmapnet.export --ablate``): the same weights with one use
of the map switched off, exported with the contract's inputs."""

import numpy as np
import pytest
import torch

from hrmapnet.contract import check_contract
from hrmapnet.export import Ablated, build_model, export
from hrmapnet.model import example_inputs


@pytest.fixture(scope="module")
def tiny():
    return build_model("tiny", seed=3)


def test_each_ablation_is_the_model_with_one_input_emptied(tiny):
    inputs = example_inputs(tiny.cfg, seed=4, valid_cells=600)
    images, ego2img, local_map, pos, label, mask = inputs
    with torch.no_grad():
        full = tiny(*inputs)
        agg = Ablated(tiny, "aggregation-only")(*inputs)
        agg_ref = tiny(images, ego2img, local_map, pos, label, torch.zeros_like(mask))
        qi = Ablated(tiny, "query-init-only")(*inputs)
        qi_ref = tiny(images, ego2img, torch.zeros_like(local_map), pos, label, mask)
    for got, want in ((agg, agg_ref), (qi, qi_ref)):
        assert all(torch.equal(g, w) for g, w in zip(got, want))
    # Each switches something off: the scores differ from the full model's (a fresh model's
    # points do not depend on the content queries yet: its regression layers start at zero).
    assert not torch.equal(agg[0], full[0]) and not torch.equal(qi[0], full[0])
    with pytest.raises(ValueError, match="aggregation-only, query-init-only"):
        Ablated(tiny, "neither")


def test_an_ablated_export_keeps_the_contract(tiny, tmp_path):
    import onnxruntime as ort

    path = str(tmp_path / "agg.onnx")
    model = Ablated(tiny, "aggregation-only").eval()
    export(model, path)
    assert check_contract(path) == []
    inputs = example_inputs(tiny.cfg, seed=5, valid_cells=600)
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    names = ["images", "ego2img", "local_map", "prior_pos", "prior_label", "prior_mask"]
    got = sess.run(["scores", "points"], {n: t.numpy() for n, t in zip(names, inputs)})
    with torch.no_grad():
        want = model(*inputs)
    assert np.abs(got[1] - want[1].numpy()).max() < 1e-4
