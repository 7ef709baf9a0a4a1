"""Training on nuScenes or rendered data sets with the global map of the paper: one ``GlobalMap`` per location, set
empty at the start of every epoch; each frame's priors are retrieved from it at the ego pose,
and after the step the frame's predictions (score > 0.4, rasterized with the client's rule)
are merged into it, so later frames in the epoch see the map built from earlier ones."""

import numpy as np
import torch

from ..config import get_config
from ..geometry import norm_to_ego
from ..global_map import GlobalMap
from ..losses import total_loss
from ..model import HRMapNet
from ..raster import query_prior, rasterize
from ..train import make_optimizer, make_schedule, targets_from_gt
from .nuscenes import NuScenesDataset

SCORE_THRESHOLD = 0.4


def frame_inputs(frame, global_map, cfg):
    """The model's inputs for one frame, priors from ``global_map``."""
    x, y, yaw = frame["pose"]
    local = global_map.local_map(x, y, yaw)
    pos, label, mask = query_prior(local.astype(np.uint8), cfg.prior_cells)
    return (
        frame["images"].unsqueeze(0),
        frame["ego2img"].unsqueeze(0),
        torch.from_numpy(local).unsqueeze(0),
        torch.from_numpy(pos).unsqueeze(0),
        torch.from_numpy(label).unsqueeze(0),
        torch.from_numpy(mask).unsqueeze(0),
    )


def predictions_raster(scores, points):
    """Elements scoring above the threshold (MapTR's post-processing) as a local raster."""
    elements = []
    s = scores[0].detach().numpy()
    p = points[0].detach().numpy().astype(np.float64)
    for q, k in zip(*np.nonzero(s > SCORE_THRESHOLD)):
        elements.append((int(k), p[q]))
    return rasterize(elements)


def train_nuscenes(config, dataroot, epochs=24, scenes=None, version="v1.0-trainval", lr=6e-4, log_every=50, **overrides):
    """MapTRv2's recipe (AdamW 6e-4, cosine, 24 epochs) with the training-time global map.
    Returns the model and the global maps (one per location) as the last epoch left them."""
    cfg = get_config(config, **overrides)
    data = NuScenesDataset(dataroot, version, scenes, (cfg.image_h, cfg.image_w))
    return train_with_global_map(cfg, data, epochs, lr, log_every)


def train_rendered(config, dirs, epochs=24, lr=6e-4, log_every=50, **overrides):
    """The same recipe on rendered data sets (``hrmap render``); their cameras must be the
    config's (``N_cam x H x W``)."""
    from .rendered import RenderedDataset

    cfg = get_config(config, **overrides)
    data = RenderedDataset(dirs)
    want = (cfg.num_cams, 3, cfg.image_h, cfg.image_w)
    got = data.sets[0].shape
    if got != want:
        raise ValueError(f"the rendered frames are {got}; config {cfg.name} takes {want}")
    return train_with_global_map(cfg, data, epochs, lr, log_every)


def train_with_global_map(cfg, data, epochs, lr=6e-4, log_every=50):
    """Trains a fresh model on ``data`` (frames as the readers give them) with one global
    map per location, emptied at the start of every epoch."""
    model = HRMapNet(cfg)
    opt = make_optimizer(model, lr=lr)
    sched = make_schedule(opt, epochs * len(data))
    maps = {}
    step = 0
    for epoch in range(epochs):
        for m in maps.values():
            m.reset()
        model.train()
        for index in range(len(data)):
            frame = data[index]
            gmap = maps.setdefault(frame["location"], GlobalMap())
            inputs = frame_inputs(frame, gmap, cfg)
            targets = targets_from_gt([frame["gt"]], cfg.num_points)
            outputs = model.forward_layers(*inputs)
            loss, parts = total_loss(outputs, targets)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
            opt.step()
            sched.step()
            logits, norm_pts = outputs[-1]
            gmap.update(*frame["pose"], predictions_raster(torch.sigmoid(logits), norm_to_ego(norm_pts)))
            if log_every and step % log_every == 0:
                print(f"epoch {epoch} step {step}: loss {float(loss.detach()):.4f} {parts}", flush=True)
            step += 1
    return model, maps
