"""Chamfer AP on hand-made frames."""

import numpy as np

from hrmapnet.metrics import average_precision, chamfer, chamfer_ap
from hrmapnet.vectors import resample_polyline


def seg(y, x0=-10.0, x1=10.0):
    return np.array([[x0, y], [x1, y]])


def test_resampling_and_chamfer():
    pts = resample_polyline(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]), 8)
    assert np.allclose(np.diff(np.linalg.norm(np.diff(pts, axis=0), axis=1)), 0)
    a = resample_polyline(seg(0.0), 100)
    b = resample_polyline(seg(0.7), 100)
    assert abs(chamfer(a, b) - 0.7) < 1e-9


def test_ap_counts_duplicates_as_false_positives_and_pools_frames():
    frames = [
        {"gt": [(0, seg(0.0))], "pred": [(0, 0.9, seg(0.2)), (0, 0.8, seg(0.1))]},
        {"gt": [(0, seg(5.0)), (2, seg(-5.0))], "pred": [(0, 0.7, seg(6.2)), (2, 0.6, seg(-5.4))]},
    ]
    res, mean = chamfer_ap(frames, thresholds=(0.5, 1.5))
    # divider at 0.5 m: TP (0.9), FP duplicate (0.8), FP 1.2 m away (0.7): P/R = 1/0.5 -> AP 0.5
    assert abs(res[0.5][0] - 0.5) < 1e-9
    # at 1.5 m the third is a TP: recall 1 reached at precision 2/3 -> 0.5 + 0.5 * 2/3
    assert abs(res[1.5][0] - (0.5 + 0.5 * 2 / 3)) < 1e-9
    assert res[0.5][2] == 1.0 and res[0.5][1] == 0.0  # no ped crossing GT: AP 0
    assert abs(average_precision(np.array([1, 0]), np.array([0.2, 0.9]), 1) - 0.5) < 1e-9
