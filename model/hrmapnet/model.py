"""HRMapNet: images -> backbone + FPN -> BEV (sampling view transform) -> map feature
aggregation with the local map -> query initialization from the prior cells -> MapTR decoder
-> class scores and 20-point polylines in ego metres."""

import torch
from torch import nn

from .backbone import FPN, ResNet
from .config import ModelConfig
from .decoder import MapDecoder
from .geometry import norm_to_ego
from .map_prior import MapFeatureAggregation, QueryInitialization
from .view_transform import SamplingViewTransform

# ImageNet statistics: the model normalizes RGB images given in [0, 1] itself.
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)

INPUT_NAMES = ["images", "ego2img", "local_map", "prior_pos", "prior_label", "prior_mask"]
OUTPUT_NAMES = ["scores", "points"]


class HRMapNet(nn.Module):
    """The model; ``forward`` is the exported contract, ``forward_layers`` feeds training."""

    def __init__(self, cfg: ModelConfig, use_map_aggregation: bool = True, use_query_init: bool = True):
        super().__init__()
        self.cfg = cfg
        c = cfg.embed_dim
        self.backbone = ResNet(cfg.backbone, cfg.backbone_width)
        self.neck = FPN(self.backbone.out_channels, c, cfg.feature_stride)
        self.view = SamplingViewTransform(c, cfg.bev_heights_m, cfg.image_h, cfg.image_w)
        self.aggregation = MapFeatureAggregation(c, cfg.num_classes)
        self.query_init = QueryInitialization(c, cfg.prior_heads, cfg.prior_cells, cfg.num_classes)
        self.use_map_aggregation = use_map_aggregation
        self.use_query_init = use_query_init
        self.instance_embed = nn.Embedding(cfg.num_instances, 2 * c)
        self.point_embed = nn.Embedding(cfg.num_points, 2 * c)
        self.decoder = MapDecoder(cfg)
        self.register_buffer("mean", torch.tensor(IMAGE_MEAN).reshape(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGE_STD).reshape(1, 3, 1, 1), persistent=False)

    def bev_features(self, images, ego2img, local_map):
        b, n = images.shape[0], images.shape[1]
        x = images.reshape(b * n, 3, images.shape[-2], images.shape[-1])
        feats = self.neck(self.backbone((x - self.mean) / self.std))
        bev = self.view(feats, ego2img)
        if self.use_map_aggregation:
            bev = self.aggregation(bev, local_map)
        return bev

    def queries(self, batch: int, prior_pos, prior_label, prior_mask):
        c = self.cfg.embed_dim
        q = (self.instance_embed.weight[:, None, :] + self.point_embed.weight[None, :, :]).reshape(-1, 2 * c)
        pos, content = q[:, :c], q[:, c:]
        # Contiguous in both paths, so the decoder runs the same kernels on the same layout and
        # an all-false prior mask reproduces the no-prior path bit for bit.
        pos = pos.unsqueeze(0).expand(batch, -1, -1).contiguous()
        content = content.unsqueeze(0).expand(batch, -1, -1).contiguous()
        if self.use_query_init:
            content = self.query_init(content, prior_pos, prior_label, prior_mask)
        return content, pos

    def forward_layers(self, images, ego2img, local_map, prior_pos, prior_label, prior_mask, detach_refs=True):
        """Per decoder layer: ``(class logits [B, Ni, 3], normalized points [B, Ni, Np, 2])``."""
        bev = self.bev_features(images, ego2img, local_map)
        content, pos = self.queries(images.shape[0], prior_pos, prior_label, prior_mask)
        return self.decoder(content, pos, bev, detach_refs)

    def forward(self, images, ego2img, local_map, prior_pos, prior_label, prior_mask):
        """The contract: ``scores [B, Ni, 3]`` (probabilities), ``points [B, Ni, 20, 2]`` (ego m)."""
        logits, ref = self.forward_layers(images, ego2img, local_map, prior_pos, prior_label, prior_mask)[-1]
        return torch.sigmoid(logits), norm_to_ego(ref)


def example_inputs(cfg: ModelConfig, batch: int = 1, seed: int = 0, valid_cells: int = 600):
    """Random inputs of the contract's shapes: images, a plausible calibration, a local map and
    ``valid_cells`` valid prior cells."""
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(batch, cfg.num_cams, 3, cfg.image_h, cfg.image_w, generator=g)
    from .synthetic import camera_rig

    ego2img = camera_rig(cfg).unsqueeze(0).expand(batch, -1, -1, -1).contiguous()
    local_map = (torch.rand(batch, 3, 200, 100, generator=g) > 0.9).to(torch.float32)
    k = cfg.prior_cells
    prior_pos = torch.full((batch, k), -1, dtype=torch.int64)
    prior_label = torch.zeros(batch, k, 3)
    prior_mask = torch.zeros(batch, k, dtype=torch.bool)
    for i in range(batch):
        cells = torch.randperm(5000, generator=g)[:valid_cells].sort().values
        prior_pos[i, :valid_cells] = cells
        prior_label[i, :valid_cells] = (torch.rand(valid_cells, 3, generator=g) > 0.5).to(torch.float32)
        prior_mask[i, :valid_cells] = True
    return images, ego2img, local_map, prior_pos, prior_label, prior_mask
