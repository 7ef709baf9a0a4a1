"""Model configurations: ``tiny`` (tests, the committed reference ONNX file), ``tiny-ground``
(the same contract with the view transform on the ground plane: the committed trained weights)
and ``nuscenes-r50`` (the paper's nuScenes setting on MapTRv2 with ResNet-50)."""

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class ModelConfig:
    """Every size the architecture depends on."""

    name: str
    # Cameras and input images (after resizing; see README for normalisation).
    num_cams: int
    image_h: int
    image_w: int
    # Backbone: "resnet18" or "resnet50"; base width (64 is the standard ResNet).
    backbone: str
    backbone_width: int
    # Channels of the FPN output, the BEV features and the decoder.
    embed_dim: int
    # Heights (metres, ego frame) sampled per BEV cell by the view transform.
    bev_heights_m: tuple
    # Instance queries x points per instance (MapTR's hierarchical queries).
    num_instances: int
    num_points: int
    # Decoder.
    decoder_layers: int
    decoder_heads: int
    deform_points: int
    ffn_dim: int
    # Query initialization: one cross-attention layer.
    prior_heads: int
    # Max prior cells (the contract's K).
    prior_cells: int = 5000
    num_classes: int = 3
    # Stride of the image features the view transform samples: 8 (FPN on C3) or 4 (on C2).
    feature_stride: int = 8


CONFIGS = {
    "tiny": ModelConfig(
        name="tiny",
        num_cams=2,
        image_h=64,
        image_w=128,
        backbone="resnet18",
        backbone_width=16,
        embed_dim=32,
        bev_heights_m=(-1.0, 0.5),
        num_instances=10,
        num_points=20,
        decoder_layers=6,
        decoder_heads=8,
        deform_points=4,
        ffn_dim=64,
        prior_heads=8,
    ),
    "nuscenes-r50": ModelConfig(
        name="nuscenes-r50",
        num_cams=6,
        image_h=480,
        image_w=800,
        backbone="resnet50",
        backbone_width=64,
        embed_dim=256,
        # The ground plane, where the map elements are (averaging four heights from -1.5 to
        # 1.5 m, as this config did, never samples the ground and smears it along the range).
        bev_heights_m=(0.0,),
        num_instances=50,
        num_points=20,
        decoder_layers=6,
        decoder_heads=8,
        deform_points=4,
        ffn_dim=512,
        prior_heads=8,
    ),
}


# The tiny contract (2 cameras of 64 x 128, 10 instance queries) with the view transform on
# the ground plane z = 0, where the markings are (the tiny config's -1.0 and 0.5 m never meet
# the ground, so each BEV cell averages the ground at 0.6x and 1.5x its range), sampled from
# stride-4 features.
CONFIGS["tiny-ground"] = replace(CONFIGS["tiny"], name="tiny-ground", bev_heights_m=(0.0,), feature_stride=4)


def get_config(name: str, **overrides) -> ModelConfig:
    """A named configuration, optionally with fields replaced (e.g. a smaller image size)."""
    if name not in CONFIGS:
        raise ValueError(f"unknown config '{name}' (expected one of {sorted(CONFIGS)})")
    return replace(CONFIGS[name], **overrides)
