"""Synthetic inputs: a camera rig with exact calibration, and small batches of random images
with random map elements (the training test's data; no camera data exists here)."""

import math

import numpy as np
import torch

from .raster import query_prior, rasterize
from .vectors import resample_polyline


def camera_rig(cfg, height_m: float = 1.5, fov_deg: float = 70.0) -> torch.Tensor:
    """``[N, 4, 4]`` ego -> pixel matrices of ``cfg.num_cams`` pinhole cameras evenly spread in
    yaw (the first looks forward), ``height_m`` above the ego origin."""
    mats = []
    w, h = cfg.image_w, cfg.image_h
    f = (w / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    k = np.array([[f, 0, w / 2.0, 0], [0, f, h / 2.0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    for i in range(cfg.num_cams):
        yaw = 2 * math.pi * i / cfg.num_cams
        z_cam = [math.cos(yaw), math.sin(yaw), 0.0]
        x_cam = [math.sin(yaw), -math.cos(yaw), 0.0]
        y_cam = [0.0, 0.0, -1.0]
        rot = np.array([x_cam, y_cam, z_cam])
        cam_from_ego = np.eye(4)
        cam_from_ego[:3, :3] = rot
        cam_from_ego[:3, 3] = -rot @ np.array([0.0, 0.0, height_m])
        mats.append(k @ cam_from_ego)
    return torch.tensor(np.stack(mats), dtype=torch.float32)


def random_elements(rng: np.random.Generator):
    """A plausible road in the window: 2 dividers, 2 boundaries (gently curved polylines) and a
    ped crossing (rectangle), as ``[(class_id, points [N, 2] ego metres)]``."""
    elements = []
    yaw = rng.uniform(-0.3, 0.3)
    offset = rng.uniform(-3.0, 3.0)
    xs = np.linspace(-28.0, 28.0, 12)
    for cls, y0 in [(0, 1.75), (0, -1.75), (2, 6.5), (2, -6.5)]:
        bend = rng.uniform(-1.0, 1.0)
        ys = offset + y0 + math.tan(yaw) * xs + bend * (xs / 28.0) ** 2
        elements.append((cls, np.stack([xs, ys], 1)))
    x0 = rng.uniform(-20.0, 15.0)
    poly = np.array([[x0, offset - 6.0], [x0 + 4.0, offset - 6.0], [x0 + 4.0, offset + 6.0], [x0, offset + 6.0]])
    elements.append((1, poly))
    return elements


def synthetic_batch(cfg, batch: int, seed: int = 0, with_prior: bool = True):
    """A batch: inputs of the contract's shapes and GT ``[(class_id, points)]`` per sample.

    The local map prior is the GT's own raster (what a converged historical map gives), its
    query prior the cells of that raster."""
    rng = np.random.default_rng(seed)
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(batch, cfg.num_cams, 3, cfg.image_h, cfg.image_w, generator=g)
    ego2img = camera_rig(cfg).unsqueeze(0).expand(batch, -1, -1, -1).contiguous()
    local, pos, label, mask, gts = [], [], [], [], []
    for _ in range(batch):
        elements = random_elements(rng)
        gts.append(elements)
        raster = rasterize(elements) if with_prior else np.zeros((3, 200, 100), np.uint8)
        p, l, m = query_prior(raster, cfg.prior_cells)
        local.append(torch.from_numpy(raster.astype(np.float32)))
        pos.append(torch.from_numpy(p))
        label.append(torch.from_numpy(l))
        mask.append(torch.from_numpy(m))
    inputs = (images, ego2img, torch.stack(local), torch.stack(pos), torch.stack(label), torch.stack(mask))
    return inputs, gts


def gt_fixed_points(gts, num_points: int):
    """GT elements resampled to ``num_points`` by arc length: ``[(class_id, [num_points, 2])]``."""
    return [[(c, resample_polyline(p, num_points, closed=(c == 1))) for c, p in sample] for sample in gts]
