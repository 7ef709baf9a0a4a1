"""MapTR's losses on every decoder layer: focal classification (weight 2), point L1 against
the matched ordering (weight 5), edge direction (1 - cosine between predicted and target
edges, weight 0.005), each normalized by the number of GT elements."""

import torch
import torch.nn.functional as F

from .geometry import norm_to_ego
from .matching import equivalent_orderings, hungarian_match, sigmoid_focal_loss, PED_CROSSING

CLS_WEIGHT, PTS_WEIGHT, DIR_WEIGHT = 2.0, 5.0, 0.005


def layer_loss(logits, points, targets):
    """One layer. ``logits [B, Q, C]``, ``points [B, Q, n, 2]`` normalized; ``targets`` per
    sample ``(classes [G] int64, points [G, n, 2] normalized)``. Returns ``(total, parts)``."""
    b, q, c = logits.shape
    cls_targets = torch.zeros_like(logits)
    pts_losses, dir_losses = [], []
    num_gt = 0
    for i, (gt_cls, gt_pts) in enumerate(targets):
        num_gt += int(gt_cls.numel())
        rows, cols, orders = hungarian_match(logits[i].detach(), points[i].detach(), gt_cls, gt_pts)
        if len(rows) == 0:
            continue
        rows_t = torch.as_tensor(rows)
        cls_targets[i, rows_t, gt_cls[torch.as_tensor(cols)]] = 1.0
        tgt = torch.stack(
            [
                equivalent_orderings(gt_pts[j], bool(gt_cls[j] == PED_CROSSING))[o]
                for j, o in zip(cols.tolist(), orders.tolist())
            ]
        )
        pred = points[i, rows_t]
        pts_losses.append((pred - tgt).abs().sum(-1).mean(-1).sum())
        pe = norm_to_ego(pred)
        te = norm_to_ego(tgt)
        pe_edges = pe[:, 1:] - pe[:, :-1]
        te_edges = te[:, 1:] - te[:, :-1]
        cos = F.cosine_similarity(pe_edges, te_edges, dim=-1)
        dir_losses.append((1 - cos).mean(-1).sum())
    norm = max(num_gt, 1)
    cls = sigmoid_focal_loss(logits, cls_targets) / norm
    zero = logits.sum() * 0.0
    pts = (torch.stack(pts_losses).sum() if pts_losses else zero) / norm
    direction = (torch.stack(dir_losses).sum() if dir_losses else zero) / norm
    total = CLS_WEIGHT * cls + PTS_WEIGHT * pts + DIR_WEIGHT * direction
    return total, {"cls": float(cls.detach()), "pts": float(pts.detach()), "dir": float(direction.detach())}


def total_loss(layer_outputs, targets):
    """Sum of the layer losses (MapTR's auxiliary losses on every decoder layer)."""
    total = 0.0
    parts = {}
    for logits, points in layer_outputs:
        t, parts = layer_loss(logits, points, targets)
        total = total + t
    return total, parts
