"""DESIGN.md's local window as the model sees it.

Local pixel ``(r, c)`` has its centre at ego ``x_r = 30 - (r + 0.5) * 0.3`` (row 0 is the
front) and ``y_c = 15 - (c + 0.5) * 0.3`` (column 0 is the left). The model works with
normalized coordinates ``(gx, gy)`` in ``[0, 1]^2``: ``gx`` runs along the columns (width) and
``gy`` along the rows (height), as ``grid_sample`` indexes an image, so
``x = 30 - 60 * gy`` and ``y = 15 - 30 * gx``.
"""

import torch

RES_M = 0.3
ROWS, COLS = 200, 100
HALF_LENGTH_M, HALF_WIDTH_M = 30.0, 15.0
QUERY_ROWS, QUERY_COLS = 100, 50


def pixel_centres_ego() -> torch.Tensor:
    """Ego ``(x, y)`` of every local pixel centre, ``[200, 100, 2]`` (float64 math)."""
    r = torch.arange(ROWS, dtype=torch.float64)
    c = torch.arange(COLS, dtype=torch.float64)
    x = HALF_LENGTH_M - (r + 0.5) * RES_M
    y = HALF_WIDTH_M - (c + 0.5) * RES_M
    return torch.stack(torch.meshgrid(x, y, indexing="ij"), dim=-1)


def query_cell_centres_ego() -> torch.Tensor:
    """Ego ``(x, y)`` of the 0.6 m cells ``r * 50 + c`` (local pixel ``(2r, 2c)``), ``[5000, 2]``."""
    return pixel_centres_ego()[::2, ::2].reshape(-1, 2)


def ego_to_norm(xy: torch.Tensor) -> torch.Tensor:
    """Ego metres ``(..., 2)`` to normalized ``(gx, gy)``."""
    gx = (HALF_WIDTH_M - xy[..., 1]) / (2 * HALF_WIDTH_M)
    gy = (HALF_LENGTH_M - xy[..., 0]) / (2 * HALF_LENGTH_M)
    return torch.stack([gx, gy], dim=-1)


def norm_to_ego(g: torch.Tensor) -> torch.Tensor:
    """Normalized ``(gx, gy)`` ``(..., 2)`` to ego metres ``(x, y)``."""
    x = HALF_LENGTH_M - 2 * HALF_LENGTH_M * g[..., 1]
    y = HALF_WIDTH_M - 2 * HALF_WIDTH_M * g[..., 0]
    return torch.stack([x, y], dim=-1)
