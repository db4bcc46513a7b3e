"""ROMA's decoder (module names follow the checkpoint's ``decoder.*``):

  proj               1x1 conv + BN per scale, applied to the encoder features
  gps["16"]          Gaussian-process regression of image 1's position embedding at image
                     0's coarse features (cosine kernel, Fourier basis, posterior mean)
  embedding_decoder  5 transformer blocks on [GP posterior, features] -> 64 x 64 anchor
                     classes + a certainty logit
  conv_refiner       per scale 16/8/4/2/1: depthwise-conv blocks on [features, warped other
                     features, displacement embedding, local correlation] -> flow and
                     certainty updates

Flows are (B, 2, h, w) normalised coordinates (x, y) in the other image with
``align_corners=False`` (pixel k of n has centre -1 + (2k + 1) / n). Batches are
symmetric: [A, B] attends to [B, A].
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .dinov2 import Attention, Mlp

ANCHORS = 64  # the classifier's anchor grid is ANCHORS x ANCHORS
REFINE_INIT = 4  # flow updates are delta * scale / (4 * scale-1 size)
SCALES = (16, 8, 4, 2, 1)


def pixel_grid(h: int, w: int, device=None) -> torch.Tensor:
    """(2, h, w): normalised (x, y) of each pixel centre."""
    ys = torch.linspace(-1 + 1 / h, 1 - 1 / h, h, device=device)
    xs = torch.linspace(-1 + 1 / w, 1 - 1 / w, w, device=device)
    return torch.stack([xs[None, :].expand(h, w), ys[:, None].expand(h, w)])


def resize_bilinear(x: torch.Tensor, size) -> torch.Tensor:
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)


class GP(nn.Module):
    """Posterior mean, at the features of image 0, of a Gaussian process fitted to the
    Fourier embedding of image 1's pixel positions over image 1's features."""

    def __init__(self, dim: int, temperature: float = 0.2, noise: float = 0.1):
        super().__init__()
        self.pos_conv = nn.Conv2d(2, dim, 1)
        self.temperature, self.noise = temperature, noise

    def kernel(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Cosine kernel exp((cos(x, y) - 1) / T) of (B, N, C) and (B, M, C) -> (B, N, M)."""
        norms = x.norm(dim=-1)[:, :, None] * y.norm(dim=-1)[:, None, :]
        return ((x @ y.transpose(1, 2) / (norms + 1e-6) - 1.0) / self.temperature).exp()

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """x (B, C, h0, w0), y (B, C, h1, w1) -> (B, dim, h0, w0). Always in float32 (the
        kernel matrix of a reduced-precision autocast is not positive definite)."""
        with torch.autocast(x.device.type, enabled=False):
            return self._posterior(x, y)

    def _posterior(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        b, _, h0, w0 = x.shape
        h1, w1 = y.shape[2:]
        basis = torch.cos(8 * math.pi * self.pos_conv(pixel_grid(h1, w1, y.device)[None]))
        targets = basis.flatten(2).transpose(1, 2).expand(b, -1, -1)  # (B, M, dim)
        x, y = x.float().flatten(2).transpose(1, 2), y.float().flatten(2).transpose(1, 2)
        k_yy = self.kernel(y, y)
        eye = torch.eye(h1 * w1, device=y.device)
        k_yy = k_yy + self.noise * eye
        k_yy = k_yy + self.noise * eye * (k_yy.diagonal(dim1=1, dim2=2) == 0)[:, None, :]
        # K_yy^-1 targets by a Cholesky solve in float64 (the official code inverts in fp32).
        weights = torch.cholesky_solve(targets.double(), torch.linalg.cholesky(k_yy.double()))
        mean = self.kernel(x, y) @ weights.float()
        return mean.transpose(1, 2).reshape(b, -1, h0, w0)


class DecoderBlock(nn.Module):
    """Pre-norm transformer block without LayerScale (qkv without bias)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads, qkv_bias=False)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, 4 * dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class EmbeddingDecoder(nn.Module):
    def __init__(self, dim: int, depth: int = 5, heads: int = 8):
        super().__init__()
        self.blocks = nn.Sequential(*(DecoderBlock(dim, heads) for _ in range(depth)))
        self.to_out = nn.Linear(dim, ANCHORS * ANCHORS + 1)

    def forward(self, posterior: torch.Tensor, features: torch.Tensor):
        """(B, C, h, w) GP posterior and features -> anchor logits (B, 4096, h, w) and
        certainty logits (B, 1, h, w). No positional encoding."""
        b, _, h, w = features.shape
        tokens = torch.cat([posterior, features], dim=1).flatten(2).transpose(1, 2)
        out = self.to_out(self.blocks(tokens)).transpose(1, 2).reshape(b, -1, h, w)
        return out[:, :-1], out[:, -1:]


def classes_to_flow(logits: torch.Tensor) -> torch.Tensor:
    """Anchor logits (B, n*n, h, w) -> flow (B, 2, h, w): the probability-weighted mean of
    the most likely anchor and its neighbours at flat index +-1 and +-n (clamped to the
    table, no 2-D wrap check, as in the official code)."""
    n2 = logits.shape[1]
    n = math.isqrt(n2)
    centres = torch.linspace(-1 + 1 / n, 1 - 1 / n, n, device=logits.device)
    anchors = torch.stack([centres.repeat(n), centres.repeat_interleave(n)], dim=1)  # x fastest
    probs = logits.softmax(dim=1)
    mode = probs.argmax(dim=1, keepdim=True)
    index = torch.cat([mode - 1, mode, mode + 1, mode - n, mode + n], dim=1).clamp(0, n2 - 1)
    weights = probs.gather(1, index)  # (B, 5, h, w)
    flow = (weights[..., None] * anchors[index]).sum(dim=1) / weights.sum(dim=1)[..., None]
    return flow.permute(0, 3, 1, 2)


GATHER_BYTES = 2**25  # rows of the other image gathered at once by the local correlation


def local_correlation(
    feat0: torch.Tensor, feat1: torch.Tensor, flow: torch.Tensor, radius: int
) -> torch.Tensor:
    """(B, (2r+1)^2, h, w): feat0 . feat1 / sqrt(C) with feat1 (the same size) sampled
    bilinearly, zero outside, on a (2r+1)^2 grid one pixel apart around each flow target,
    row offsets outer (the official local correlation).

    The grid's points share their bilinear fractions, so the dot products are taken once
    with the (2r+2)^2 integer pixels around each target (gathered from a zero-padded
    channel-last copy, a bounded block at a time) and blended: fewer products than sampling
    every point, and no (B, C, h, w, (2r+1)^2) tensor."""
    b, c, h, w = feat0.shape
    pad = 2 * radius + 2  # a target far outside reads only this zero border
    padded_h, padded_w = h + 2 * pad, w + 2 * pad
    rows = F.pad(feat1, (pad, pad, pad, pad)).permute(0, 2, 3, 1).reshape(-1, c)
    x = ((flow[:, 0] + 1) * w - 1) / 2  # pixel coordinates, align_corners=False
    y = ((flow[:, 1] + 1) * h - 1) / 2
    x0, y0 = x.floor(), y.floor()
    fx, fy = (x - x0).reshape(-1, 1, 1), (y - y0).reshape(-1, 1, 1)
    x0 = x0.nan_to_num(-pad).clamp(-radius - 2, w + radius).long()
    y0 = y0.nan_to_num(-pad).clamp(-radius - 2, h + radius).long()
    batch = torch.arange(b, device=flow.device)[:, None, None] * (padded_h * padded_w)
    corner = (batch + (y0 + pad) * padded_w + x0 + pad).reshape(-1)
    span = torch.arange(-radius, radius + 2, device=flow.device)
    offsets = (span[:, None] * padded_w + span[None, :]).reshape(-1)
    query = (feat0.permute(0, 2, 3, 1).reshape(-1, c) / math.sqrt(c))[:, :, None]
    dots = torch.empty(len(corner), len(offsets), dtype=feat0.dtype, device=feat0.device)
    step = max(1, GATHER_BYTES // (feat0.element_size() * len(offsets) * c))
    for start in range(0, len(corner), step):
        index = (corner[start : start + step, None] + offsets).reshape(-1)
        values = rows.index_select(0, index).reshape(-1, len(offsets), c)
        dots[start : start + step] = torch.bmm(values, query[start : start + step])[..., 0]
    dots = dots.reshape(-1, len(span), len(span))
    top = (1 - fx) * dots[:, :-1, :-1] + fx * dots[:, :-1, 1:]
    bottom = (1 - fx) * dots[:, 1:, :-1] + fx * dots[:, 1:, 1:]
    corr = (1 - fy) * top + fy * bottom
    return corr.reshape(b, h, w, -1).permute(0, 3, 1, 2)


def _block(dim: int, kernel: int) -> nn.Sequential:
    """Depthwise conv + BN + ReLU + 1x1 conv (indices 0, 1, 2, 3 as in the checkpoint)."""
    return nn.Sequential(
        nn.Conv2d(dim, dim, kernel, padding=kernel // 2, groups=dim),
        nn.BatchNorm2d(dim),
        nn.ReLU(inplace=True),
        nn.Conv2d(dim, dim, 1),
    )


class ConvRefiner(nn.Module):
    def __init__(self, dim: int, displacement_dim: int, radius: int, hidden: int = 8):
        super().__init__()
        self.radius = radius
        self.block1 = _block(dim, 5)
        self.hidden_blocks = nn.Sequential(*(_block(dim, 5) for _ in range(hidden)))
        self.out_conv = nn.Conv2d(dim, 3, 1)
        self.disp_emb = nn.Conv2d(2, displacement_dim, 1)

    def inputs(self, x, y, flow, scale_factor: float) -> torch.Tensor:
        """[x, y warped by flow, displacement embedding, local correlation] (B, dim, h, w)."""
        h, w = x.shape[2:]
        warped = F.grid_sample(y, flow.permute(0, 2, 3, 1), mode="bilinear", align_corners=False)
        displacement = flow - pixel_grid(h, w, flow.device)[None]
        parts = [x, warped, self.disp_emb(40 / 32 * scale_factor * displacement)]
        if self.radius:
            parts.append(local_correlation(x, y, flow, self.radius))
        return torch.cat(parts, dim=1)

    def forward(self, x, y, flow, scale_factor: float = 1.0):
        """x, y (B, C, h, w) features of the image and of its partner, flow (B, 2, h, w)
        -> flow update (B, 2, h, w) and certainty update (B, 1, h, w), both raw."""
        d = self.inputs(x, y, flow, scale_factor).contiguous(memory_format=torch.channels_last)
        out = self.out_conv(self.hidden_blocks(self.block1(d)))
        return out[:, :2], out[:, 2:]


class Decoder(nn.Module):
    def __init__(self, coarse_dim: int, medium_dim: int):
        super().__init__()
        m, half = medium_dim, medium_dim // 2
        self.embedding_decoder = EmbeddingDecoder(2 * m)
        self.gps = nn.ModuleDict({"16": GP(m)})
        widths = {16: (coarse_dim, m), 8: (512, m), 4: (256, half), 2: (128, 64), 1: (64, 9)}
        self.proj = nn.ModuleDict(
            {
                str(s): nn.Sequential(nn.Conv2d(i, o, 1), nn.BatchNorm2d(o))
                for s, (i, o) in widths.items()
            }
        )
        # (displacement embedding, local-correlation radius) per scale
        refiners = {16: (128, 7), 8: (64, 3), 4: (32, 2), 2: (16, 0), 1: (6, 0)}
        self.conv_refiner = nn.ModuleDict(
            {
                str(s): ConvRefiner(2 * widths[s][1] + emb + (2 * r + 1) ** 2 * (r > 0), emb, r)
                for s, (emb, r) in refiners.items()
            }
        )

    def forward(self, features: dict[int, torch.Tensor], scale_factor: float = 1.0, start=None):
        """Coarse-to-fine flow of a symmetric batch.

        Args:
            features: projected features of [A, B] per scale: {16: ..., 8: ..., 1: ...}
                for a first pass, {8, 4, 2, 1} for the upsampling pass.
            scale_factor: resolution of this pass over the first pass's.
            start: (flow, certainty logits) of a previous pass, resized to scale 8.

        Returns:
            {scale: (flow (2, 2, h, w), certainty logits (2, 1, h, w))}: A->B and B->A,
            logits summed over the scales so far.
        """
        h1, w1 = features[1].shape[2:]
        norm = torch.tensor([REFINE_INIT * w1, REFINE_INIT * h1], device=features[1].device)
        scales = SCALES if start is None else SCALES[1:]
        if start is not None:
            flow, certainty = (resize_bilinear(t, features[8].shape[2:]) for t in start)
        out = {}
        for scale in scales:
            x = features[scale]
            y = x.flip(0)  # the partner of each image
            if scale == 16:
                cls, certainty = self.embedding_decoder(self.gps["16"](x, y), x)
                flow = classes_to_flow(cls)
            delta_flow, delta_certainty = self.conv_refiner[str(scale)](x, y, flow, scale_factor)
            flow = flow + scale * delta_flow / norm[None, :, None, None]
            certainty = certainty + delta_certainty
            out[scale] = (flow, certainty)
            if scale != 1:
                size = features[scale // 2].shape[2:]
                flow, certainty = resize_bilinear(flow, size), resize_bilinear(certainty, size)
        return out
