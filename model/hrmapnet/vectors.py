"""Polylines: resampling evenly by arc length (open or closed)."""

import numpy as np


def resample_polyline(points, n: int, closed: bool = False) -> np.ndarray:
    """``n`` points evenly spaced by arc length along ``points`` ``[M, 2]``. A closed polygon
    is walked from its first point around and back (the closing edge included) and its ``n``
    points do not repeat the first one."""
    pts = np.asarray(points, dtype=np.float64)
    if closed:
        pts = np.concatenate([pts, pts[:1]], axis=0)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    if total <= 0.0:
        return np.repeat(pts[:1], n, axis=0)
    targets = np.linspace(0.0, total, n + 1 if closed else n)
    if closed:
        targets = targets[:-1]
    x = np.interp(targets, cum, pts[:, 0])
    y = np.interp(targets, cum, pts[:, 1])
    return np.stack([x, y], axis=1)
