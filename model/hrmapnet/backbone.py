"""Image backbone (ResNet-18 / ResNet-50 topology, torchvision's parameter names so its
checkpoints load) and a light FPN neck that returns one feature map, at stride 8 or 4.

No weights are downloaded: ``load_backbone_weights`` reads a local file (e.g. torchvision's
ImageNet checkpoint, saved with ``torch.save(model.state_dict(), path)``)."""

from typing import List

import torch
import torch.nn.functional as F
from torch import nn


class BasicBlock(nn.Module):
    """ResNet-18/34 block."""

    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes)
            )
        nn.init.zeros_(self.bn2.weight)  # start as the identity (stable at random init)

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(out + identity)


class Bottleneck(nn.Module):
    """ResNet-50 block."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        out_planes = planes * self.expansion
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, out_planes, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_planes)
        self.downsample = None
        if stride != 1 or inplanes != out_planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, out_planes, 1, stride, bias=False),
                nn.BatchNorm2d(out_planes),
            )
        nn.init.zeros_(self.bn3.weight)

    def forward(self, x):
        out = F.relu(self.bn1(self.conv1(x)))
        out = F.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        identity = x if self.downsample is None else self.downsample(x)
        return F.relu(out + identity)


_LAYOUTS = {"resnet18": (BasicBlock, (2, 2, 2, 2)), "resnet50": (Bottleneck, (3, 4, 6, 3))}


class ResNet(nn.Module):
    """ResNet returning the stride-4, 8, 16 and 32 stages (C2, C3, C4, C5)."""

    def __init__(self, depth: str, width: int = 64):
        super().__init__()
        if depth not in _LAYOUTS:
            raise ValueError(f"unknown backbone '{depth}' (expected {sorted(_LAYOUTS)})")
        block, layers = _LAYOUTS[depth]
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        inplanes = width
        self.out_channels: List[int] = []
        for i, n in enumerate(layers):
            planes = width * 2**i
            blocks = []
            for b in range(n):
                stride = 2 if (b == 0 and i > 0) else 1
                blocks.append(block(inplanes, planes, stride))
                inplanes = planes * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
            self.out_channels.append(inplanes)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        c2 = self.layer1(x)
        c3 = self.layer2(c2)
        c4 = self.layer3(c3)
        c5 = self.layer4(c4)
        return [c2, c3, c4, c5]


class FPN(nn.Module):
    """Lateral 1x1 convolutions, top-down nearest upsampling and addition, one 3x3 output
    convolution on the finest level used: C3 (stride 8) or, with ``stride=4``, C2.

    There is a lateral for every stage whatever the stride, so the state dict's names do not
    depend on it (at stride 8 the C2 lateral is unused, as it always was)."""

    def __init__(self, in_channels: List[int], out_channels: int, stride: int = 8):
        super().__init__()
        if stride not in (4, 8):
            raise ValueError(f"FPN stride {stride}: expected 4 or 8")
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_channels, 1) for c in in_channels)
        self.output = nn.Conv2d(out_channels, out_channels, 3, padding=1)
        self.first = 0 if stride == 4 else 1

    def forward(self, feats):
        feats = feats[self.first :]
        lateral = list(self.lateral)[self.first :]
        x = lateral[-1](feats[-1])
        for lat, f in zip(reversed(lateral[:-1]), reversed(feats[:-1])):
            x = lat(f) + F.interpolate(x, size=f.shape[-2:], mode="nearest")
        return self.output(x)


def load_backbone_weights(backbone: ResNet, path: str) -> List[str]:
    """Loads a local state dict (torchvision names; ``fc.*`` ignored); returns missing keys."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    result = backbone.load_state_dict(state, strict=False)
    if result.unexpected_keys:
        raise ValueError(f"{path}: unexpected keys {result.unexpected_keys[:5]}")
    return list(result.missing_keys)
