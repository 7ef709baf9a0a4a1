"""The view transform puts what the cameras see where it is on the ground.

The rendered images themselves are fed to the view transform as 3-channel features (stride 1,
no learned layer): a ground marking then lands on its ground-truth pixels only if the BEV cells
are projected to the ground plane, z = 0 in the ego frame (docs/DESIGN.md, "Camera renderer").
The ``tiny`` config samples -1.0 and 0.5 m, never the ground: a cell at range x averages the
ground at 0.6x and 1.5x, and the dividers vanish into the road beside them. ``tiny-ground``
samples z = 0 and finds them (docs/results.md, "Trained weights")."""

import os

import numpy as np
import torch
from scipy.ndimage import binary_dilation

from hrmapnet.config import get_config
from hrmapnet.data.rendered import RenderedDataset
from hrmapnet.raster import rasterize
from hrmapnet.view_transform import SamplingViewTransform

HELDOUT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "testdata", "heldout-7fab2350")


def divider_contrast(config: str) -> float:
    """Mean BEV brightness on the dividers minus that of the road 0.6-1.5 m beside them."""
    cfg = get_config(config)
    data = RenderedDataset(HELDOUT)
    view = SamplingViewTransform(3, cfg.bev_heights_m, cfg.image_h, cfg.image_w)
    view.out = torch.nn.Identity()
    on, beside = [], []
    with torch.no_grad():
        for i in range(len(data)):
            frame = data[i]
            images = torch.as_tensor(frame["images"]).float()
            ego2img = torch.as_tensor(frame["ego2img"]).float().unsqueeze(0)
            bev = view(images, ego2img)[0].mean(0).numpy()
            dividers = [(c, p) for c, p in frame["gt"] if c == 0 and len(p) >= 2]
            mask = rasterize(dividers, half_width=0.15)[0] > 0
            near = binary_dilation(mask, iterations=5) & ~binary_dilation(mask, iterations=2)
            seen = bev > 0
            if (mask & seen).any() and (near & seen).any():
                on.append(bev[mask & seen].mean())
                beside.append(bev[near & seen].mean())
    assert len(on) >= 10, f"only {len(on)} frames show a divider"
    return float(np.mean(on) - np.mean(beside))


def test_the_ground_plane_transform_finds_the_dividers_and_the_tiny_heights_do_not():
    ground = divider_contrast("tiny-ground")
    tiny = divider_contrast("tiny")
    # Measured 2026-12-22: tiny-ground +0.071, tiny -0.005 (25 frames).
    assert ground > 0.04, ground
    assert abs(tiny) < 0.02, tiny
