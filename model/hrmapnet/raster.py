"""The client's rasterizer and query prior (docs/client.md), in numpy: the priors the
training loop feeds the model are built exactly as a vehicle builds them."""

import numpy as np

from .vectors import resample_polyline  # noqa: F401  (re-exported for callers)

_R = np.arange(200)
_C = np.arange(100)
X_R = 30.0 - (_R + 0.5) * 0.3
Y_C = 15.0 - (_C + 0.5) * 0.3
TIE_EPS_M = 1e-9


def _segment_mask(a, b, half_width):
    px = X_R[:, None] - a[0]
    py = Y_C[None, :] - a[1]
    dx, dy = b[0] - a[0], b[1] - a[1]
    len2 = dx * dx + dy * dy
    t = np.zeros_like(px * py) if len2 == 0 else np.clip((px * dx + py * dy) / len2, 0.0, 1.0)
    ex, ey = px - t * dx, py - t * dy
    lim = half_width + TIE_EPS_M
    return ex * ex + ey * ey <= lim * lim


def _inside(poly):
    x = X_R[:, None]
    y = Y_C[None, :]
    odd = np.zeros((200, 100), dtype=bool)
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        crosses = (a[0] <= x) != (b[0] <= x)
        if a[0] == b[0]:
            continue
        ycross = a[1] + (x - a[0]) * (b[1] - a[1]) / (b[0] - a[0])
        odd ^= crosses & (y <= ycross)
    return odd


def rasterize(elements, half_width: float = 0.45) -> np.ndarray:
    """``[(class_id, points [N, 2] ego metres)]`` -> uint8 ``[3, 200, 100]`` of 0/1; class 1
    (ped crossing) is a closed polygon whose inside counts."""
    out = np.zeros((3, 200, 100), dtype=bool)
    for cls, pts in elements:
        pts = np.asarray(pts, dtype=np.float64)
        if len(pts) < 2 or not np.isfinite(pts).all():
            raise ValueError("an element needs at least 2 finite points")
        segs = list(zip(pts[:-1], pts[1:]))
        if cls == 1:
            segs.append((pts[-1], pts[0]))
            if len(pts) >= 3:
                out[1] |= _inside(pts)
        for a, b in segs:
            out[cls] |= _segment_mask(a, b, half_width)
    return out.astype(np.uint8)


def gt_raster(gt) -> np.ndarray:
    """A frame's ground truth ``[(class_id, points)]`` as a local raster (``rasterize``; elements
    with fewer than 2 points left out): what a map built from the ground truth gives in the
    window."""
    return rasterize([(c, p) for c, p in gt if len(p) >= 2])


def query_prior(local: np.ndarray, capacity: int = 5000):
    """``(prior_pos int64 [K], prior_label float32 [K, 3], prior_mask bool [K])`` of a 0/1 local
    map: rows and columns 0, 2, 4, ...; valid cells in row-major order, -1 / 0 / False padded."""
    q = local[:, ::2, ::2]
    valid = np.flatnonzero(q.reshape(3, -1).any(axis=0))
    if len(valid) > capacity:
        valid = valid[(np.arange(capacity) * len(valid)) // capacity]
    pos = np.full(capacity, -1, dtype=np.int64)
    label = np.zeros((capacity, 3), dtype=np.float32)
    mask = np.zeros(capacity, dtype=bool)
    pos[: len(valid)] = valid
    label[: len(valid)] = q.reshape(3, -1)[:, valid].T
    mask[: len(valid)] = True
    return pos, label, mask
