"""ELoFTR's backbone: RepVGG-A1 stages 0-3 on a one-channel image (1/2, 1/4, 1/8), with an
optional fixed input layer in front (our models): the gradient-orientation field, MIND-style
self-similarity, or both stacked."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class RepVGGBlock(nn.Module):
    """3x3 conv+BN, 1x1 conv+BN and (when shapes allow) an identity BN, summed, ReLU.
    ``fuse`` folds the three branches into one 3x3 convolution (exact in eval mode)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__()
        self.rbr_dense = _conv_bn(in_channels, out_channels, 3, stride, 1)
        self.rbr_1x1 = _conv_bn(in_channels, out_channels, 1, stride, 0)
        self.rbr_identity = (
            nn.BatchNorm2d(in_channels) if in_channels == out_channels and stride == 1 else None
        )
        self.fused: nn.Conv2d | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fused is not None:
            return F.relu(self.fused(x))
        out = self.rbr_dense(x) + self.rbr_1x1(x)
        if self.rbr_identity is not None:
            out = out + self.rbr_identity(x)
        return F.relu(out)

    @torch.no_grad()
    def fuse(self) -> None:
        conv = self.rbr_dense.conv
        kernel, bias = fold_bn(conv.weight, self.rbr_dense.bn)
        kernel_1x1, bias_1x1 = fold_bn(self.rbr_1x1.conv.weight, self.rbr_1x1.bn)
        kernel = kernel + F.pad(kernel_1x1, [1, 1, 1, 1])
        bias = bias + bias_1x1
        if self.rbr_identity is not None:
            identity = torch.zeros_like(conv.weight)
            identity[torch.arange(conv.in_channels), torch.arange(conv.in_channels), 1, 1] = 1.0
            kernel_id, bias_id = fold_bn(identity, self.rbr_identity)
            kernel, bias = kernel + kernel_id, bias + bias_id
        self.fused = conv_of(kernel, bias, conv.stride, 1)
        self.rbr_dense = self.rbr_1x1 = self.rbr_identity = None


def _conv_bn(in_channels, out_channels, kernel, stride, padding) -> nn.Sequential:
    block = nn.Sequential()
    block.add_module(
        "conv", nn.Conv2d(in_channels, out_channels, kernel, stride, padding, bias=False)
    )
    block.add_module("bn", nn.BatchNorm2d(out_channels))
    return block


def fold_bn(kernel: torch.Tensor, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    std = (bn.running_var + bn.eps).sqrt()
    scale = bn.weight / std
    return kernel * scale.reshape(-1, 1, 1, 1), bn.bias - bn.running_mean * scale


@torch.no_grad()
def conv_of(kernel: torch.Tensor, bias: torch.Tensor, stride, padding) -> nn.Conv2d:
    """A convolution with the given (out, in, k, k) kernel and bias."""
    conv = nn.Conv2d(kernel.shape[1], kernel.shape[0], kernel.shape[2], stride, padding)
    conv.weight.copy_(kernel)
    conv.bias.copy_(bias)
    return conv


class OrientationField(nn.Module):
    """A fixed, parameter-free input layer: the image's gradient field as three channels,
    magnitude m and m * (cos 2θ, sin 2θ), each divided by the local mean magnitude (9x9).
    Doubling the angle makes it blind to contrast polarity (a dark-on-bright edge in one
    modality, bright-on-dark in another) and the local division to contrast scale, so a
    small model need not learn those invariances from data."""

    def __init__(self):
        super().__init__()
        gauss = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0
        sobel = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0
        self.register_buffer("smooth", torch.outer(gauss, gauss)[None, None], persistent=False)
        self.register_buffer("sobel", torch.stack([sobel, sobel.T])[:, None], persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) grey in [0, 1] -> (N, 3, H, W), in float32 under bf16 autocast too
        (its divisions by the magnitude lose too much in bf16)."""
        with torch.autocast(image.device.type, enabled=False):
            return self._field(image.float())

    def _field(self, image: torch.Tensor) -> torch.Tensor:
        smooth = F.conv2d(F.pad(image, (2, 2, 2, 2), mode="replicate"), self.smooth)
        gx, gy = F.conv2d(F.pad(smooth, (1, 1, 1, 1), mode="replicate"), self.sobel).unbind(1)
        magnitude = torch.sqrt(gx * gx + gy * gy + 1e-12)
        local = F.avg_pool2d(magnitude[:, None], (9, 1), 1, (4, 0), count_include_pad=False)
        local = F.avg_pool2d(local, (1, 9), 1, (0, 4), count_include_pad=False)  # separable
        floor = 0.1 * magnitude.mean(dim=(1, 2), keepdim=True)[:, None] + 1e-3
        scale = 1.0 / (local + floor)
        cos2, sin2 = (gx * gx - gy * gy) / magnitude, 2.0 * gx * gy / magnitude
        return torch.stack([magnitude, cos2, sin2], dim=1) * scale


class SelfSimilarity(nn.Module):
    """A fixed, parameter-free input layer after MIND (Heinrich et al. 2012, "MIND: Modality
    independent neighbourhood descriptor"): for each pixel x and neighbour offset r, the
    patch distance D_r = G * (I - I(. + r))^2 (G the 5x5 binomial patch weight, I smoothed by
    it too), divided by the local variance V = mean_r D_r, as exp(-D_r / V) normalised so
    that the largest channel is 1. Differences are squared, so contrast inversion leaves it
    unchanged, and V cancels any locally linear intensity change (a monotonic remap).

    The neighbourhood is the 2D six-neighbourhood: 1 px at 60 deg steps, interpolated
    bilinearly. MIND's 2D four-neighbourhood cannot tell an edge at 45 deg from a flat patch
    (its four distances are equal for both); six directions encode every edge angle. As in
    MIND, V is floored at 1e-3 of its image mean, so flat images stay finite."""

    def __init__(self):
        super().__init__()
        gauss = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0
        angles = [k * math.pi / 3 for k in range(6)]
        shifts = torch.stack([_shift_kernel(math.cos(a), math.sin(a)) for a in angles])
        self.register_buffer("smooth", torch.outer(gauss, gauss)[None, None], persistent=False)
        self.register_buffer("shifts", shifts[:, None], persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) grey in [0, 1] -> (N, 6, H, W) in (0, 1], in float32 under autocast
        too (the ratio D / V of small squared differences needs it)."""
        with torch.autocast(image.device.type, enabled=False):
            return self._descriptor(image.float())

    def _descriptor(self, image: torch.Tensor) -> torch.Tensor:
        smooth = F.conv2d(F.pad(image, (2, 2, 2, 2), mode="replicate"), self.smooth)
        shifted = F.conv2d(F.pad(smooth, (1, 1, 1, 1), mode="replicate"), self.shifts)
        squared = (smooth - shifted) ** 2
        patch = self.smooth.expand(6, 1, 5, 5)
        distance = F.conv2d(F.pad(squared, (2, 2, 2, 2), mode="replicate"), patch, groups=6)
        variance = distance.mean(dim=1, keepdim=True)
        floor = 1e-3 * variance.mean(dim=(1, 2, 3), keepdim=True) + 1e-12
        variance = torch.maximum(variance, floor)
        return torch.exp(-(distance - distance.amin(dim=1, keepdim=True)) / variance)


def _shift_kernel(dx: float, dy: float) -> torch.Tensor:
    """3x3 kernel whose correlation samples the image at (x + dx, y + dy), |dx|, |dy| <= 1,
    bilinearly."""
    taps = torch.tensor([-1.0, 0.0, 1.0])
    return torch.outer((1 - (taps - dy).abs()).clamp(min=0), (1 - (taps - dx).abs()).clamp(min=0))


class StackedInputs(nn.Module):
    """Several input layers' channels, concatenated in order."""

    def __init__(self, layers: list[nn.Module]):
        super().__init__()
        self.layers = nn.ModuleList(layers)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return torch.cat([layer(image) for layer in self.layers], dim=1)


# name -> (layer, channels); the model config's "input" names one, or several joined by "+".
INPUT_LAYERS = {
    "grey": (nn.Identity, 1),
    "orientation": (OrientationField, 3),
    "self_similarity": (SelfSimilarity, 6),
}


def input_layer(name: str) -> tuple[nn.Module, int]:
    """The input layer ``name`` names ("orientation+self_similarity": both, stacked) and its
    channel count."""
    parts = name.split("+")
    unknown = [p for p in parts if p not in INPUT_LAYERS]
    if unknown:
        raise ValueError(
            f"unknown input {name!r}; known: {sorted(INPUT_LAYERS)}, or several joined by '+'"
        )
    if len(parts) == 1:
        layer, channels = INPUT_LAYERS[name]
        return layer(), channels
    layers = [INPUT_LAYERS[p][0]() for p in parts]
    return StackedInputs(layers), sum(INPUT_LAYERS[p][1] for p in parts)


class Backbone(nn.Module):
    """RepVGG stages: returns features at 1/8 (coarse), 1/4 and 1/2."""

    def __init__(self, conf: dict):
        super().__init__()
        self.input, channels = input_layer(conf["input"])
        dims, blocks = conf["block_dims"], conf["stage_blocks"]
        self.layer0 = RepVGGBlock(channels, dims[0], stride=2)
        self.layer1 = _stage(dims[0], dims[0], blocks[1], stride=1)
        self.layer2 = _stage(dims[0], dims[1], blocks[2], stride=2)
        self.layer3 = _stage(dims[1], dims[2], blocks[3], stride=2)

    def forward(self, image: torch.Tensor):
        """image (N, 1, H, W) -> (N, 256, H/8, W/8), (N, 128, H/4, W/4), (N, 64, H/2, W/2)."""
        x1 = self.layer1(self.layer0(self.input(image)))
        x2 = self.layer2(x1)
        return self.layer3(x2), x2, x1


def _stage(in_channels: int, out_channels: int, count: int, stride: int) -> nn.Sequential:
    blocks = [RepVGGBlock(in_channels, out_channels, stride)]
    blocks += [RepVGGBlock(out_channels, out_channels, 1) for _ in range(count - 1)]
    return nn.Sequential(*blocks)
