"""VGG19 with batch norm (Simonyan & Zisserman 2015), the first 40 layers of torchvision's
``vgg19_bn().features`` with the same indices, so that the checkpoint's
``encoder.cnn.layers.<index>`` names load. ROMA's fine features are the activations right
before each max-pool: strides 1, 2, 4, 8 with 64, 128, 256, 512 channels.
"""

from __future__ import annotations

import torch
from torch import nn

# Convolutions per stage of VGG19; each is conv 3x3 + BN + ReLU, each stage ends in a max-pool.
STAGES = ((64, 2), (128, 2), (256, 4), (512, 4))


def _layers() -> list[nn.Module]:
    layers: list[nn.Module] = []
    channels = 3
    for width, convs in STAGES:
        for _ in range(convs):
            layers += [nn.Conv2d(channels, width, 3, padding=1), nn.BatchNorm2d(width), nn.ReLU()]
            channels = width
        layers.append(nn.MaxPool2d(2, 2))
    return layers


class VGG19(nn.Module):
    def __init__(self):
        super().__init__()
        self.layers = nn.ModuleList(_layers())

    def forward(self, image: torch.Tensor) -> dict[int, torch.Tensor]:
        """(B, 3, H, W) -> {1: (B, 64, H, W), 2: (B, 128, H/2, W/2), 4: (B, 256, H/4, W/4),
        8: (B, 512, H/8, W/8)}; the last max-pool's output is not needed and not computed."""
        features, stride, x = {}, 1, image
        for layer in self.layers:
            if isinstance(layer, nn.MaxPool2d):
                features[stride] = x
                stride *= 2
                if stride > 8:
                    break
            x = layer(x)
        return features
