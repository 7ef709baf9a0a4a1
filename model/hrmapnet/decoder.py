"""A MapTR-style decoder: hierarchical queries (instance x point), decoupled self-attention
(within each instance, then across instances, as MapTRv2), deformable cross-attention on the
BEV through ``grid_sample``, an FFN, and per-layer heads with iterative point refinement."""

import math

import torch
import torch.nn.functional as F
from torch import nn


class MultiHeadAttention(nn.Module):
    """Plain scaled dot-product attention (MatMul/Softmax in ONNX)."""

    def __init__(self, channels: int, heads: int):
        super().__init__()
        self.q = nn.Linear(channels, channels)
        self.k = nn.Linear(channels, channels)
        self.v = nn.Linear(channels, channels)
        self.o = nn.Linear(channels, channels)
        self.heads = heads

    def forward(self, q_in, k_in, v_in):
        b, nq, c = q_in.shape
        nk = k_in.shape[1]
        h, d = self.heads, c // self.heads
        q = self.q(q_in).reshape(b, nq, h, d).transpose(1, 2)
        k = self.k(k_in).reshape(b, nk, h, d).transpose(1, 2)
        v = self.v(v_in).reshape(b, nk, h, d).transpose(1, 2)
        attn = torch.softmax(torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(d)), dim=-1)
        return self.o(torch.matmul(attn, v).transpose(1, 2).reshape(b, nq, c))


class DeformableBEVAttention(nn.Module):
    """Each query samples ``points`` locations per head around its reference point on the BEV
    (offsets and weights predicted from the query), bilinearly, and sums them with softmax
    weights (Deformable DETR on one level)."""

    def __init__(self, channels: int, heads: int, points: int):
        super().__init__()
        self.heads, self.points = heads, points
        self.offsets = nn.Linear(channels, heads * points * 2)
        self.weights = nn.Linear(channels, heads * points)
        self.value = nn.Conv2d(channels, channels, 1)
        self.out = nn.Linear(channels, channels)
        nn.init.zeros_(self.offsets.weight)
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)
        # Deformable DETR's start: points on rays in each head's direction, in BEV pixels.
        angles = torch.arange(heads, dtype=torch.float32) * (2 * math.pi / heads)
        dirs = torch.stack([angles.cos(), angles.sin()], -1)
        dirs = dirs / dirs.abs().max(-1, keepdim=True).values
        grid = dirs[:, None, :] * torch.arange(1, points + 1, dtype=torch.float32)[None, :, None]
        with torch.no_grad():
            self.offsets.bias.copy_(grid.reshape(-1))

    def forward(self, query, ref, bev):
        b, nq, c = query.shape
        h, p = self.heads, self.points
        height, width = bev.shape[-2], bev.shape[-1]
        value = self.value(bev).reshape(b * h, c // h, height, width)
        scale = torch.tensor([1.0 / width, 1.0 / height], dtype=query.dtype, device=query.device)
        off = self.offsets(query).reshape(b, nq, h, p, 2) * scale
        loc = ref.reshape(b, nq, 1, 1, 2) + off
        grid = (loc * 2.0 - 1.0).permute(0, 2, 1, 3, 4).reshape(b * h, nq, p, 2)
        sampled = F.grid_sample(value, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        w = torch.softmax(self.weights(query).reshape(b, nq, h, p), dim=-1)
        w = w.permute(0, 2, 1, 3).reshape(b * h, 1, nq, p)
        out = (sampled * w).sum(dim=-1).reshape(b, c, nq).transpose(1, 2)
        return self.out(out)


class DecoderLayer(nn.Module):
    """Intra-instance and inter-instance self-attention, deformable BEV cross-attention, FFN
    (post-norm, as DETR/MapTR)."""

    def __init__(self, channels, heads, points, ffn_dim, num_instances, num_points):
        super().__init__()
        self.ni, self.np = num_instances, num_points
        self.intra = MultiHeadAttention(channels, heads)
        self.inter = MultiHeadAttention(channels, heads)
        self.cross = DeformableBEVAttention(channels, heads, points)
        self.ffn = nn.Sequential(nn.Linear(channels, ffn_dim), nn.ReLU(inplace=True), nn.Linear(ffn_dim, channels))
        self.norms = nn.ModuleList(nn.LayerNorm(channels) for _ in range(4))

    def forward(self, x, pos, ref, bev):
        b, nq, c = x.shape
        ni, np_ = self.ni, self.np
        # within each instance: [B*Ni, Np, C]
        xq = (x + pos).reshape(b * ni, np_, c)
        x = self.norms[0](x + self.intra(xq, xq, x.reshape(b * ni, np_, c)).reshape(b, nq, c))
        # across instances, per point index: [B*Np, Ni, C]
        def across(t):
            return t.reshape(b, ni, np_, c).transpose(1, 2).reshape(b * np_, ni, c)

        xq = across(x + pos)
        y = self.inter(xq, xq, across(x)).reshape(b, np_, ni, c).transpose(1, 2).reshape(b, nq, c)
        x = self.norms[1](x + y)
        x = self.norms[2](x + self.cross(x + pos, ref, bev))
        return self.norms[3](x + self.ffn(x))


def inverse_sigmoid(x, eps: float = 1e-5):
    x = x.clamp(0.0, 1.0)
    return torch.log(x.clamp(min=eps) / (1.0 - x).clamp(min=eps))


class MapDecoder(nn.Module):
    """Runs the layers; returns per layer ``(class logits [B, Ni, 3], points [B, Ni, Np, 2])``
    with points normalized ``(gx, gy)`` in ``[0, 1]``."""

    def __init__(self, cfg):
        super().__init__()
        c = cfg.embed_dim
        self.cfg = cfg
        self.layers = nn.ModuleList(
            DecoderLayer(c, cfg.decoder_heads, cfg.deform_points, cfg.ffn_dim, cfg.num_instances, cfg.num_points)
            for _ in range(cfg.decoder_layers)
        )
        self.ref_init = nn.Linear(c, 2)
        self.reg = nn.ModuleList(
            nn.Sequential(nn.Linear(c, c), nn.ReLU(inplace=True), nn.Linear(c, 2)) for _ in range(cfg.decoder_layers)
        )
        self.cls = nn.ModuleList(
            nn.Sequential(nn.Linear(c, c), nn.ReLU(inplace=True), nn.Linear(c, cfg.num_classes))
            for _ in range(cfg.decoder_layers)
        )
        prior_prob = 0.01  # focal-loss bias init: start with low scores
        for head in self.cls:
            nn.init.constant_(head[-1].bias, -math.log((1 - prior_prob) / prior_prob))
        for head in self.reg:
            nn.init.zeros_(head[-1].weight)
            nn.init.zeros_(head[-1].bias)

    def forward(self, x, pos, bev, detach_refs: bool = True):
        b = x.shape[0]
        ni, np_ = self.cfg.num_instances, self.cfg.num_points
        ref = torch.sigmoid(self.ref_init(pos))
        outputs = []
        for layer, reg, cls in zip(self.layers, self.reg, self.cls):
            x = layer(x, pos, ref, bev)
            new_ref = torch.sigmoid(inverse_sigmoid(ref) + reg(x))
            logits = cls(x.reshape(b, ni, np_, -1).mean(dim=2))
            outputs.append((logits, new_ref.reshape(b, ni, np_, 2)))
            ref = new_ref.detach() if detach_refs else new_ref
        return outputs
