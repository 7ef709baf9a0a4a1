"""Training demonstrably learns: a synthetic batch (random images, a road's elements, the
local map prior from them) is overfitted on CPU; the loss drops by at least 90% and the
Chamfer AP at 1.0 m reaches at least 0.9 on that batch. Bad settings are refused before any
work."""

import numpy as np
import pytest
import torch

from hrmapnet.metrics import chamfer_ap
from hrmapnet.train import overfit_synthetic

STEPS = 300


def frames_of(model, inputs, gts):
    model.eval()
    with torch.no_grad():
        scores, points = model(*inputs)
    frames = []
    for i, sample in enumerate(gts):
        # Ped crossings are evaluated as closed outlines (first point repeated at the end).
        closed = lambda c, p: np.concatenate([p, p[:1]]) if c == 1 else p  # noqa: E731
        gt = [(c, closed(c, np.asarray(p))) for c, p in sample]
        # As MapTR's post-processing: every (query, class) pair is a candidate with its score.
        pred = []
        for q in range(scores.shape[1]):
            pts = points[i, q].numpy().astype(np.float64)
            for k in range(scores.shape[2]):
                pred.append((k, float(scores[i, q, k]), closed(k, pts)))
        frames.append({"gt": gt, "pred": pred})
    return frames


def test_overfitting_a_synthetic_batch():
    model, inputs, gts, history = overfit_synthetic("tiny", steps=STEPS, batch=2, seed=0)
    first, last = history[0], float(np.mean(history[-5:]))
    assert last <= 0.1 * first, f"loss {first:.3f} -> {last:.3f}"
    aps, _ = chamfer_ap(frames_of(model, inputs, gts), thresholds=(1.0,))
    mean_ap = float(np.mean(aps[1.0]))
    assert mean_ap >= 0.9, aps


def test_bad_training_settings_are_refused_before_any_work(capsys):
    from hrmapnet.train import main

    for argv, message in (
        (["--gt-map-prob", "1.5"], "not a probability"),
        (["--backbone-lr-mult", "-1"], "expected 0 (a frozen backbone) or more"),
        (["--backbone-lr-mult", "nan"], "expected 0 (a frozen backbone) or more"),
    ):
        with pytest.raises(SystemExit):
            main(argv)
        assert message in capsys.readouterr().err, argv
