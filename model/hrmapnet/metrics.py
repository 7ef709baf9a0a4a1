"""Chamfer AP, the community protocol of MapTR: every polyline resampled to 100 points by arc
length; Chamfer distance = mean of the two directed mean nearest-point distances; per frame
and class, predictions by descending score, a true positive when the nearest GT (by Chamfer)
is within the threshold and not yet taken; precision/recall pooled over frames; AP = area under
the monotone PR curve (VOC "area")."""

import numpy as np

from .vectors import resample_polyline


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    return 0.5 * (d.min(axis=1).mean() + d.min(axis=0).mean())


def average_precision(tp: np.ndarray, scores: np.ndarray, num_gt: int) -> float:
    if num_gt == 0:
        return 0.0
    order = np.argsort(-scores, kind="stable")
    tp = tp[order].astype(np.float64)
    fp = 1.0 - tp
    tp_c, fp_c = np.cumsum(tp), np.cumsum(fp)
    recall = tp_c / num_gt
    precision = tp_c / np.maximum(tp_c + fp_c, np.finfo(np.float64).eps)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def chamfer_ap(frames, num_classes: int = 3, thresholds=(0.5, 1.0, 1.5), num_samples: int = 100):
    """``frames``: ``[{"gt": [(class, points)], "pred": [(class, score, points)]}]`` in metres.
    Returns ``{threshold: [AP per class]}`` and the mean over classes and thresholds."""
    result = {}
    for thr in thresholds:
        aps = []
        for k in range(num_classes):
            tps, scores, num_gt = [], [], 0
            for f in frames:
                gts = [resample_polyline(p, num_samples) for c, p in f["gt"] if c == k]
                preds = sorted(
                    ((s, resample_polyline(p, num_samples)) for c, s, p in f["pred"] if c == k),
                    key=lambda t: -t[0],
                )
                num_gt += len(gts)
                taken = [False] * len(gts)
                for s, p in preds:
                    scores.append(s)
                    if not gts:
                        tps.append(0)
                        continue
                    d = [chamfer(p, g) for g in gts]
                    j = int(np.argmin(d))
                    if d[j] <= thr and not taken[j]:
                        taken[j] = True
                        tps.append(1)
                    else:
                        tps.append(0)
            aps.append(average_precision(np.array(tps), np.array(scores, dtype=np.float64), num_gt))
        result[thr] = aps
    mean = float(np.mean([ap for aps in result.values() for ap in aps]))
    return result, mean


def closed(cls: int, points: np.ndarray) -> np.ndarray:
    """A crossing's outline with its first point repeated at the end (the evaluation's
    convention, as the replays score it); other classes unchanged."""
    points = np.asarray(points, dtype=np.float64)
    return np.vstack([points, points[:1]]) if cls == 1 and len(points) else points


def frame_record(gt, scores, points, threshold: float = 0.4):
    """One frame for ``chamfer_ap``: the GT ``[(class, points)]`` and the model's outputs
    (``scores [Q, 3]``, ``points [Q, n, 2]`` ego metres), keeping the (query, class) pairs
    scoring above ``threshold`` as the vehicle library does (the replays' rule)."""
    scores = np.asarray(scores)
    points = np.asarray(points, dtype=np.float64)
    pred = [
        (int(k), float(scores[q, k]), closed(int(k), points[q]))
        for q, k in zip(*np.nonzero(scores > threshold))
    ]
    return {"gt": [(c, closed(c, p)) for c, p in gt], "pred": pred}
