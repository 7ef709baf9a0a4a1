"""Training on nuScenes or rendered data sets with the paper's training-time global map
(``hrmapnet.train_loop``: in process, or shared through an HRMap server)."""

from ..config import get_config
from ..train_loop import train_with_map
from .nuscenes import NuScenesDataset


def train_nuscenes(config, dataroot, epochs=24, scenes=None, version="v1.0-trainval", lr=6e-4, log_every=50, overrides=None, **options):
    """MapTRv2's recipe (AdamW 6e-4, cosine, 24 epochs) with the training-time global map.
    Returns the model and the maps as the last epoch left them."""
    cfg = get_config(config, **(overrides or {}))
    data = NuScenesDataset(dataroot, version, scenes, (cfg.image_h, cfg.image_w))
    return train_with_map(cfg, data, epochs, lr, log_every, **options)


def train_rendered(config, dirs, epochs=24, lr=6e-4, log_every=50, overrides=None, **options):
    """The same recipe on rendered data sets (``hrmap render``); their cameras must be the
    config's (``N_cam x H x W``)."""
    from .rendered import RenderedDataset

    cfg = get_config(config, **(overrides or {}))
    data = RenderedDataset(dirs)
    check_cameras(cfg, data)
    return train_with_map(cfg, data, epochs, lr, log_every, **options)


def check_cameras(cfg, data):
    """Refuses rendered frames whose cameras are not the config's."""
    want = (cfg.num_cams, 3, cfg.image_h, cfg.image_w)
    got = data.sets[0].shape
    if got != want:
        raise ValueError(f"the rendered frames are {got}; config {cfg.name} takes {want}")
