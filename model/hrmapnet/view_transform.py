"""The BEV view transform: sampling with ``grid_sample`` (BEVFormer's projection of BEV
points into the cameras, without its learned attention weights, as in Simple-BEV).

Each BEV cell centre of DESIGN.md's local window (200 x 100 at 0.3 m) is lifted to a few
heights, projected into every camera with ``ego2img`` (ego frame to pixel coordinates,
homogeneous), and the image features are sampled bilinearly where the point lies in front
of the camera and inside the image; the samples are averaged over all hits. Every op exports
to plain ONNX (MatMul, Div, GridSample, ReduceSum)."""

import torch
import torch.nn.functional as F
from torch import nn

from .geometry import COLS, ROWS, pixel_centres_ego


class SamplingViewTransform(nn.Module):
    """Image features ``[B*N, C, h, w]`` + ``ego2img [B, N, 4, 4]`` -> BEV ``[B, C, 200, 100]``."""

    def __init__(self, channels: int, heights_m, image_h: int, image_w: int):
        super().__init__()
        centres = pixel_centres_ego().reshape(-1, 2)
        planes = []
        for z in heights_m:
            z_col = torch.full((centres.shape[0], 1), float(z), dtype=torch.float64)
            ones = torch.ones_like(z_col)
            planes.append(torch.cat([centres, z_col, ones], dim=1).T.to(torch.float32))
        # [Z, 4, 20000]: homogeneous ego points of every cell at every height.
        self.register_buffer("points", torch.stack(planes), persistent=False)
        self.image_h, self.image_w = image_h, image_w
        self.out = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, feats: torch.Tensor, ego2img: torch.Tensor) -> torch.Tensor:
        b, n = ego2img.shape[0], ego2img.shape[1]
        c = feats.shape[1]
        mats = ego2img.reshape(b * n, 4, 4)
        acc = None
        hits = None
        for z in range(self.points.shape[0]):
            proj = torch.matmul(mats, self.points[z])  # [BN, 4, P]
            depth = proj[:, 2]
            in_front = depth > 1e-3
            safe = torch.where(in_front, depth, torch.ones_like(depth))
            gx = proj[:, 0] / safe / self.image_w * 2.0 - 1.0
            gy = proj[:, 1] / safe / self.image_h * 2.0 - 1.0
            valid = in_front & (gx > -1.0) & (gx < 1.0) & (gy > -1.0) & (gy < 1.0)
            grid = torch.stack([gx, gy], dim=-1).unsqueeze(1)  # [BN, 1, P, 2]
            grid = torch.where(valid.unsqueeze(1).unsqueeze(-1), grid, torch.full_like(grid, -2.0))
            sampled = F.grid_sample(feats, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
            w = valid.to(feats.dtype)
            sampled = sampled[:, :, 0, :] * w.unsqueeze(1)  # [BN, C, P]
            s = sampled.reshape(b, n, c, -1).sum(dim=1)
            h = w.reshape(b, n, -1).sum(dim=1)
            acc = s if acc is None else acc + s
            hits = h if hits is None else hits + h
        bev = acc / hits.clamp(min=1.0).unsqueeze(1)
        return self.out(bev.reshape(b, c, ROWS, COLS))
