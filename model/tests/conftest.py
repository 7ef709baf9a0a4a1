"""Shared fixtures: models built once per session (exports are the slow part)."""

import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
torch.set_num_threads(2)

# The nuScenes config at a smaller image size in tests (the architecture is the same; the full
# 6 x 480 x 800 input only makes the run slower).
CONFIGS = {"tiny": {}, "nuscenes-r50": {"image_h": 128, "image_w": 224}}


@pytest.fixture(scope="session", params=sorted(CONFIGS))
def model(request):
    from hrmapnet.export import build_model

    return build_model(request.param, seed=0, **CONFIGS[request.param])
