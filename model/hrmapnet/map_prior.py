"""The paper's two uses of the historical map (HRMapNet, Sec. 3.3 and 3.4).

- ``MapFeatureAggregation``: a map encoder turns the local map ``M^l`` into extra BEV features
  ``F_M``, kept only where the local map has an element (zero elsewhere), and the fused BEV is
  ``F_BEV = Conv(Concat(F_I + F_M, M^l))``.
- ``QueryInitialization``: the base queries (instance x point) cross-attend (8 heads) to map
  prior embeddings ``PE(p) + Linear(M^l(p))`` of the valid 0.6 m cells, padding masked; the
  result is added to the queries, gated by "any valid cell", so with no valid cell the queries
  pass unchanged, bit for bit.
"""

import math

import torch
from torch import nn

from .geometry import HALF_LENGTH_M, HALF_WIDTH_M, query_cell_centres_ego


class MapFeatureAggregation(nn.Module):
    """``(F_I [B, C, 200, 100], M^l [B, 3, 200, 100]) -> F_BEV [B, C, 200, 100]``."""

    def __init__(self, channels: int, num_classes: int = 3):
        super().__init__()
        half = max(channels // 2, 8)
        self.encoder = nn.Sequential(
            nn.Conv2d(num_classes, half, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(half, channels, 3, padding=1),
        )
        self.fuse = nn.Sequential(
            nn.Conv2d(channels + num_classes, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, f_i: torch.Tensor, local_map: torch.Tensor) -> torch.Tensor:
        has_element = (local_map.amax(dim=1, keepdim=True) > 0).to(f_i.dtype)
        f_m = self.encoder(local_map) * has_element
        return self.fuse(torch.cat([f_i + f_m, local_map], dim=1))


def sine_embedding(xy_norm: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of normalized 2-D positions ``[N, 2]`` in ``[-1, 1]`` -> ``[N, dim]``."""
    quarter = dim // 4
    freqs = torch.exp(torch.arange(quarter, dtype=torch.float64) * (-math.log(1000.0) / max(quarter, 1)))
    parts = []
    for axis in range(2):
        angles = xy_norm[:, axis : axis + 1].to(torch.float64) * math.pi * freqs * 10.0
        parts += [torch.sin(angles), torch.cos(angles)]
    emb = torch.cat(parts, dim=1)
    if emb.shape[1] < dim:
        emb = torch.cat([emb, torch.zeros(emb.shape[0], dim - emb.shape[1], dtype=emb.dtype)], dim=1)
    return emb.to(torch.float32)


class QueryInitialization(nn.Module):
    """``queries [B, Nq, C]`` + prior cells -> initialized queries ``[B, Nq, C]``."""

    def __init__(self, channels: int, heads: int, num_cells: int = 5000, num_classes: int = 3):
        super().__init__()
        if channels % heads:
            raise ValueError(f"{channels} channels do not split into {heads} heads")
        centres = query_cell_centres_ego()
        xy_norm = torch.stack([centres[:, 0] / HALF_LENGTH_M, centres[:, 1] / HALF_WIDTH_M], dim=1)
        self.register_buffer("cell_pe", sine_embedding(xy_norm, channels)[:num_cells], persistent=False)
        self.pe_proj = nn.Linear(channels, channels)
        self.label = nn.Linear(num_classes, channels)
        self.q = nn.Linear(channels, channels)
        self.k = nn.Linear(channels, channels)
        self.v = nn.Linear(channels, channels)
        self.o = nn.Linear(channels, channels)
        self.heads = heads

    def forward(self, queries, prior_pos, prior_label, prior_mask):
        b, nq, c = queries.shape
        k_cells = prior_pos.shape[1]
        h, d = self.heads, c // self.heads
        pos = prior_pos.clamp(0, self.cell_pe.shape[0] - 1)
        pe = self.cell_pe[pos.reshape(-1)].reshape(b, k_cells, c)
        kv = self.pe_proj(pe) + self.label(prior_label)
        q = self.q(queries).reshape(b, nq, h, d).transpose(1, 2)
        k = self.k(kv).reshape(b, k_cells, h, d).transpose(1, 2)
        v = self.v(kv).reshape(b, k_cells, h, d).transpose(1, 2)
        logits = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(d))
        mask = prior_mask.reshape(b, 1, 1, k_cells)
        logits = torch.where(mask, logits, torch.full_like(logits, -1e9))
        attn = torch.softmax(logits, dim=-1)
        out = torch.matmul(attn, v).transpose(1, 2).reshape(b, nq, c)
        gate = prior_mask.any(dim=1).to(queries.dtype).reshape(b, 1, 1)
        return queries + gate * self.o(out)
