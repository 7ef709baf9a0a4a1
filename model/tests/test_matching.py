"""Permutation-equivalent matching on hand-made cases."""

import torch

from hrmapnet.matching import equivalent_orderings, hungarian_match


def line(n=20, y=0.3):
    t = torch.linspace(0.1, 0.9, n)
    return torch.stack([t, torch.full_like(t, y)], dim=1)


def square(n=20):
    # 20 points around a square (5 per side), counter-clockwise from (0.4, 0.4).
    corners = torch.tensor([[0.4, 0.4], [0.6, 0.4], [0.6, 0.6], [0.4, 0.6]])
    pts = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        for k in range(5):
            pts.append(a + (b - a) * k / 5)
    return torch.stack(pts)


def confident(classes, num_classes=3):
    logits = torch.full((len(classes), num_classes), -6.0)
    for i, c in enumerate(classes):
        logits[i, c] = 6.0
    return logits


def test_orderings_count():
    assert equivalent_orderings(line(), closed=False).shape == (2, 20, 2)
    assert equivalent_orderings(square(), closed=True).shape == (40, 20, 2)


def test_a_reversed_polyline_matches_the_reverse_ordering():
    gt = line()
    pred = gt.flip(0).unsqueeze(0)
    rows, cols, orders = hungarian_match(confident([0]), pred, torch.tensor([0]), gt.unsqueeze(0))
    assert (rows.tolist(), cols.tolist(), orders.tolist()) == ([0], [0], [1])


def test_a_shifted_and_reversed_polygon_matches_that_ordering():
    gt = square()
    # Start at point 7 and go clockwise: ordering 20 + s of the reversed list.
    rev = gt.flip(0)
    for s in (0, 3, 11):
        pred = torch.roll(rev, -s, dims=0).unsqueeze(0)
        _, _, orders = hungarian_match(confident([1]), pred, torch.tensor([1]), gt.unsqueeze(0))
        assert orders.tolist() == [20 + s]
    for s in (0, 5, 19):
        pred = torch.roll(gt, -s, dims=0).unsqueeze(0)
        _, _, orders = hungarian_match(confident([1]), pred, torch.tensor([1]), gt.unsqueeze(0))
        assert orders.tolist() == [s]


def test_a_polyline_is_not_matched_cyclically():
    # A shifted polyline is not equivalent: its best ordering is one of the two directions.
    gt = line()
    pred = torch.roll(gt, -5, dims=0).unsqueeze(0)
    _, _, orders = hungarian_match(confident([2]), pred, torch.tensor([2]), gt.unsqueeze(0))
    assert orders.tolist()[0] in (0, 1)


def test_hungarian_assigns_each_prediction_its_own_element():
    gts = torch.stack([line(y=0.2), line(y=0.8), square()])
    classes = torch.tensor([0, 2, 1])
    # Predictions in another order, one reversed, plus a stray one.
    preds = torch.stack([square(), line(y=0.8).flip(0), line(y=0.5), line(y=0.2)])
    logits = confident([1, 2, 0, 0])
    rows, cols, orders = hungarian_match(logits, preds, classes, gts)
    pairs = sorted(zip(rows.tolist(), cols.tolist(), orders.tolist()))
    assert pairs == [(0, 2, 0), (1, 1, 1), (3, 0, 0)]
