"""HRMapNet (ECCV 2024) on a MapTRv2-style baseline, written to export to plain ONNX.

The model consumes camera images with calibration and the two priors the HRMap client builds
from the crowdsourced map (DESIGN.md): the local map ``[3, 200, 100]`` for BEV feature
aggregation and the valid 0.6 m cells for query initialization. Its I/O contract is pinned in
``model/README.md`` and validated by the Rust client at load.
"""

from .config import CONFIGS, ModelConfig, get_config
from .model import HRMapNet

__all__ = ["CONFIGS", "HRMapNet", "ModelConfig", "get_config"]
