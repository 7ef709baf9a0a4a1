"""The committed trained weights (``model/hrmapnet-tiny-rendered.onnx``, made by
``scripts/train-rendered``) on the committed rendered held-out set (``testdata/heldout-7fab2350``:
``hrmap render`` of the Argoverse 2 log 7fab2350, which no training run saw, urban preset):
Chamfer mAP with the oracle's map above the mAP without it, each above a floor set well below
the measured values (docs/results.md "Trained weights"); and the file keeps the contract."""

import os

import pytest

from hrmapnet.contract import check_contract
from hrmapnet.data.rendered import RenderedDataset
from hrmapnet.heldout import evaluate

MODEL_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WEIGHTS = os.path.join(MODEL_DIR, "hrmapnet-tiny-rendered.onnx")
HELDOUT = os.path.join(MODEL_DIR, "testdata", "heldout-7fab2350")
# Measured 2026-12-20: empty 0.0034, oracle 0.0316 (docs/results.md "Trained weights").
EMPTY_FLOOR, ORACLE_FLOOR = 0.001, 0.015


def test_the_committed_weights_keep_the_contract_and_fit():
    assert check_contract(WEIGHTS) == []
    assert os.path.getsize(WEIGHTS) <= 10 * 1024 * 1024


def test_the_oracles_map_helps_the_trained_model_on_held_out_frames():
    data = RenderedDataset(HELDOUT)
    assert len(data) > 0
    result = evaluate(WEIGHTS, data)
    print(result)
    assert result["empty"] >= EMPTY_FLOOR, result
    assert result["oracle"] >= ORACLE_FLOOR, result
    assert result["oracle"] > result["empty"], result


def test_a_missing_model_is_a_clear_error(tmp_path):
    with pytest.raises(Exception, match="no-such.onnx|NO_SUCHFILE|File doesn't exist"):
        evaluate(str(tmp_path / "no-such.onnx"), RenderedDataset(HELDOUT))
