"""MapTR's permutation-equivalent targets and Hungarian matching.

A polyline of ``n`` points has two equivalent orderings (forward, reversed); a closed polygon
(ped crossing) has ``2n``: every cyclic shift of its start, in both directions. A prediction is
compared with every ordering of a GT element and the closest one is its target."""

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

PED_CROSSING = 1


def equivalent_orderings(points: torch.Tensor, closed: bool) -> torch.Tensor:
    """``[n, 2]`` -> ``[k, n, 2]``: k = 2 for a polyline, 2n for a closed polygon (shift s of
    the forward order first, then shift s of the reversed order)."""
    n = points.shape[0]
    if not closed:
        return torch.stack([points, points.flip(0)])
    fwd = [torch.roll(points, -s, dims=0) for s in range(n)]
    rev_base = points.flip(0)
    rev = [torch.roll(rev_base, -s, dims=0) for s in range(n)]
    return torch.stack(fwd + rev)


def pad_orderings(gt_points, gt_classes, max_orders: int):
    """GT ``[G, n, 2]`` -> orderings ``[G, max_orders, n, 2]`` and a validity mask ``[G, max_orders]``."""
    g, n = gt_points.shape[0], gt_points.shape[1]
    orders = gt_points.new_zeros(g, max_orders, n, 2)
    valid = torch.zeros(g, max_orders, dtype=torch.bool)
    for i in range(g):
        o = equivalent_orderings(gt_points[i], bool(gt_classes[i] == PED_CROSSING))
        orders[i, : o.shape[0]] = o
        valid[i, : o.shape[0]] = True
    return orders, valid


def points_cost(pred, orders, valid):
    """Mean L1 distance of each prediction ``[P, n, 2]`` to each GT's closest ordering:
    ``(cost [P, G], best ordering [P, G])``."""
    diff = (pred[:, None, None] - orders[None]).abs().sum(-1).mean(-1)  # [P, G, O]
    diff = torch.where(valid[None], diff, torch.full_like(diff, float("inf")))
    return diff.min(dim=-1)


def focal_cost(logits, gt_classes, alpha=0.25, gamma=2.0, eps=1e-8):
    """MapTR's focal classification cost ``[P, G]``."""
    p = logits.sigmoid()
    neg = -(1 - alpha) * p.pow(gamma) * (1 - p + eps).log()
    pos = -alpha * (1 - p).pow(gamma) * (p + eps).log()
    return (pos - neg)[:, gt_classes]


def hungarian_match(logits, pred_points, gt_classes, gt_points, cls_weight=2.0, pts_weight=5.0):
    """Matches predictions ``logits [P, C]``, ``pred_points [P, n, 2]`` (normalized) to GT
    ``gt_classes [G]``, ``gt_points [G, n, 2]``; returns ``(pred index, gt index, ordering index)``
    arrays of the matched pairs."""
    if gt_classes.numel() == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    max_orders = 2 * gt_points.shape[1]
    orders, valid = pad_orderings(gt_points, gt_classes, max_orders)
    with torch.no_grad():
        pcost, best = points_cost(pred_points, orders, valid)
        cost = cls_weight * focal_cost(logits, gt_classes) + pts_weight * pcost
    rows, cols = linear_sum_assignment(cost.cpu().numpy())
    return rows, cols, best[rows, cols].cpu().numpy()


def sigmoid_focal_loss(logits, targets, alpha=0.25, gamma=2.0):
    """Sum of the sigmoid focal loss over all elements."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    loss = ce * (1 - p_t).pow(gamma)
    loss = loss * (alpha * targets + (1 - alpha) * (1 - targets))
    return loss.sum()
