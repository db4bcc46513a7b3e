"""The ROMA network and MatchAnything's inference: stretch both images to the coarse
resolution, run DINOv2 + VGG and the decoder on the symmetric batch [A, B], refine again
at the upsampling resolution (VGG only), attenuate and squash the certainty.

Pure: tensors in, new tensors out. Coordinates are normalised (x, y) with
``align_corners=False``; ``matcher.py`` maps them to pixels.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import pairwise
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .decoder import Decoder, pixel_grid, resize_bilinear
from .dinov2 import VIT_LARGE, DinoV2
from .vgg import VGG19

NETWORK_CONF: dict[str, Any] = {
    "vit": VIT_LARGE,  # DINOv2 width, depth, heads (ViT-L/14)
    "medium_dim": 512,  # width of the projected stride-16/8 features and of the GP
    "coarse_res": 560,  # first pass: both images stretched to this square
    "upsample_res": 864,  # second pass (refiners 8..1 only) at this square
}

# Rough share of the run time per stage on a CPU, for progress reports.
STAGES = (
    (0.00, "coarse pass: VGG19 features"),
    (0.10, "coarse pass: DINOv2 features"),
    (0.45, "coarse pass: decoder"),
    (0.70, "upsampling pass: VGG19 features"),
    (0.82, "upsampling pass: refiners"),
)


def stretch(image: torch.Tensor, size: int) -> torch.Tensor:
    """(3, H, W) -> (3, size, size): antialiased bicubic, aspect not kept, not clamped
    (torchvision's Resize on tensors, as the official pre-processing)."""
    return F.interpolate(
        image[None], size=(size, size), mode="bicubic", align_corners=False, antialias=True
    )[0]


class RomaNetwork(nn.Module):
    """``cnn`` and ``decoder`` hold the checkpoint's weights, ``dinov2`` the DINOv2 file's."""

    def __init__(self, conf: dict | None = None):
        super().__init__()
        self.conf = {**NETWORK_CONF, **(conf or {})}
        vit = self.conf["vit"]
        self.dinov2 = DinoV2(**vit)
        self.cnn = VGG19()
        self.decoder = Decoder(vit["dim"], self.conf["medium_dim"])

    def trained_modules(self) -> nn.ModuleDict:
        """The modules stored in ``matchanything_roma.ckpt``, under the names our key
        mapping produces (``cnn.*``, ``decoder.*``)."""
        return nn.ModuleDict({"cnn": self.cnn, "decoder": self.decoder})

    @torch.no_grad()
    def fuse(self) -> RomaNetwork:
        """Fold every BatchNorm into the convolution before it (exact in eval mode; call
        after loading weights) and store convolutions channels-last for oneDNN."""
        for container in self.modules():
            children = list(container.named_children())
            for (_, conv), (name, norm) in pairwise(children):
                if isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d):
                    scale = norm.weight / (norm.running_var + norm.eps).sqrt()
                    bias = conv.bias if conv.bias is not None else torch.zeros_like(scale)
                    conv.weight.mul_(scale.reshape(-1, 1, 1, 1))
                    conv.bias = nn.Parameter((bias - norm.running_mean) * scale + norm.bias)
                    setattr(container, name, nn.Identity())
        return self.to(memory_format=torch.channels_last)

    def fine_features(self, images: torch.Tensor) -> dict[int, torch.Tensor]:
        """Projected VGG features {1, 2, 4, 8} of (B, 3, R, R) images, one image at a time
        (half the peak memory of a batch)."""
        proj = self.decoder.proj
        per_image = []
        for image in images.contiguous(memory_format=torch.channels_last).split(1):
            per_image.append({s: proj[str(s)](f) for s, f in self.cnn(image).items()})
        return {s: torch.cat([f[s] for f in per_image]) for s in per_image[0]}

    def forward(
        self,
        image0: torch.Tensor,
        image1: torch.Tensor,
        progress: Callable[[float, str], None] | None = None,
    ) -> dict[str, Any]:
        """Dense matching of A = image0 (source) and B = image1 (target).

        Args:
            image0, image1: (3, H, W) float RGB in [0, 1], any sizes (each is stretched).
            progress: optional ``progress(fraction, stage)`` called as stages start.

        Returns:
            warp: (R, 2R, 4), R = upsample_res: columns 0..R-1 are A's grid with rows
                (x_A, y_A, x_B, y_B), (x_B, y_B) where A's pixel goes in B; columns
                R..2R-1 are B's grid with (x_A, y_A) = B->A flow and B's pixel centres.
            certainty: (R, 2R) in [0, 1], 0 where the flow left the image.
            coarse, upsampled: the decoder outputs {scale: (flow, logits)} of each pass.
        """
        report = progress or (lambda fraction, stage: None)
        low, high = self.conf["coarse_res"], self.conf["upsample_res"]
        report(*STAGES[0])
        images = torch.stack([stretch(image0, low), stretch(image1, low)])
        fine = self.fine_features(images)
        report(*STAGES[1])
        fine[16] = self.decoder.proj["16"](self.dinov2(images))
        report(*STAGES[2])
        coarse = self.decoder(fine)
        del fine
        report(*STAGES[3])
        images = torch.stack([stretch(image0, high), stretch(image1, high)])
        fine = self.fine_features(images)
        report(*STAGES[4])
        upsampled = self.decoder(fine, high / low, start=coarse[1])
        del fine
        return {
            **dense_warp(upsampled[1], coarse[16][1], high),
            "coarse": coarse,
            "upsampled": upsampled,
        }


def dense_warp(finest, coarse_logits: torch.Tensor, size: int) -> dict[str, torch.Tensor]:
    """The official output: logits minus 0.5 x (negative part of the stride-16 logits,
    resized), sigmoid, zero where the flow leaves [-1, 1]; flow clamped; both directions
    side by side (see ``RomaNetwork.forward``)."""
    flow, logits = finest
    low = resize_bilinear(coarse_logits, (size, size))
    certainty = (logits - 0.5 * low * (low < 0)).sigmoid()
    certainty = certainty.masked_fill((flow.abs() > 1).any(dim=1, keepdim=True), 0.0)
    flow = flow.clamp(-1, 1)
    grid = pixel_grid(size, size, flow.device)
    forward = torch.cat([grid, flow[0]]).permute(1, 2, 0)
    backward = torch.cat([flow[1], grid]).permute(1, 2, 0)
    return {
        "warp": torch.cat([forward, backward], dim=1),
        "certainty": torch.cat([certainty[0, 0], certainty[1, 0]], dim=1),
    }
