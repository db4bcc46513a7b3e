"""DINOv2 vision transformer (Oquab et al. 2023) for inference, with the parameter names
of Meta's released files so that ``dinov2_vitl14_pretrain.pth`` loads strictly.

ROMA uses the final-norm patch tokens of the frozen ViT-L/14 as its stride-14 ("16")
features; nothing else of the model is needed at inference.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

VIT_LARGE = {"dim": 1024, "depth": 24, "heads": 16}  # dinov2_vitl14
VIT_SMALL = {"dim": 384, "depth": 12, "heads": 6}  # dinov2_vits14 (width of the fixtures' ViT)
PATCH = 14
TRAIN_SIZE = 518  # the position table covers 37 x 37 patches
NORM_EPS = 1e-6


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int, qkv_bias: bool = True):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, N, C) -> (B, N, C): softmax(q k^T / sqrt(C / heads)) v, then proj."""
        b, n, c = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class LayerScale(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Block(nn.Module):
    """Pre-norm block with LayerScale: x + ls1(attn(norm1 x)), then x + ls2(mlp(norm2 x))."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=NORM_EPS)
        self.attn = Attention(dim, heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=NORM_EPS)
        self.mlp = Mlp(dim, 4 * dim)
        self.ls2 = LayerScale(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class PatchEmbed(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, PATCH, stride=PATCH)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, (H / 14) * (W / 14), dim) tokens, row-major."""
        return self.proj(image).flatten(2).transpose(1, 2)


class DinoV2(nn.Module):
    """The ViT; ``depth`` may be lowered for small test models of the same code."""

    def __init__(self, dim: int, depth: int, heads: int):
        super().__init__()
        side = TRAIN_SIZE // PATCH
        self.cls_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, side * side + 1, dim))
        self.mask_token = nn.Parameter(torch.zeros(1, dim))  # training only; in the file
        self.patch_embed = PatchEmbed(dim)
        self.blocks = nn.ModuleList(Block(dim, heads) for _ in range(depth))
        self.norm = nn.LayerNorm(dim, eps=NORM_EPS)

    def position_table(self, rows: int, cols: int) -> torch.Tensor:
        """(1, 1 + rows * cols, dim): the class position and the 37 x 37 table resized to
        rows x cols, bicubic, driven by the scale factor (n + 0.1) / 37 as in the
        official code (the 0.1 keeps the output size from rounding down)."""
        side = math.isqrt(self.pos_embed.shape[1] - 1)
        if rows == cols == side:
            return self.pos_embed
        table = self.pos_embed[:, 1:].reshape(1, side, side, -1).permute(0, 3, 1, 2)
        table = F.interpolate(
            table.float(),
            scale_factor=((rows + 0.1) / side, (cols + 0.1) / side),
            mode="bicubic",
            align_corners=False,
        )
        table = table.permute(0, 2, 3, 1).reshape(1, rows * cols, -1).to(self.pos_embed.dtype)
        return torch.cat([self.pos_embed[:, :1], table], dim=1)

    def tokens(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, 1 + (H / 14) * (W / 14), dim) after the blocks, before the
        final norm; the class token first."""
        rows, cols = image.shape[2] // PATCH, image.shape[3] // PATCH
        x = self.patch_embed(image)
        x = torch.cat([self.cls_token.expand(len(x), -1, -1), x], dim=1)
        x = x + self.position_table(rows, cols)
        for block in self.blocks:
            x = block(x)
        return x

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, dim, H / 14, W / 14): normalised patch tokens as a map."""
        rows, cols = image.shape[2] // PATCH, image.shape[3] // PATCH
        patches = self.norm(self.tokens(image))[:, 1:]
        return patches.transpose(1, 2).reshape(len(image), -1, rows, cols)
