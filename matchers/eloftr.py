"""MatchAnything-ELoFTR: the semi-dense matcher of MatchAnything (He et al. 2025), an
EfficientLoFTR "full" model (Wang et al., CVPR 2024), written for this project so that
the official ``matchanything_eloftr.ckpt`` loads into it strictly.

Architecture (module names follow the checkpoint):
  backbone        RepVGG-A1 stages 0-3 on a 1-channel image: 1/2 (64), 1/4 (128), 1/8 (256)
                  (our models may put a fixed gradient-orientation layer in front, ``input``)
  loftr_coarse    4 x (self, cross) aggregated-attention layers at 1/8 with rotary encoding
  coarse matching dual softmax, threshold, border removal (no mutual check by default)
  fine_preprocess FPN up to full resolution (64 channels), 8x8 / 10x10 windows
  fine matching   stage 1: best pixel pair in the window; stage 2: 3x3 soft-argmax offset

The model is pure: tensors in, a dict of new tensors out. Its coordinates follow the
official code ("pixel index - 3.5", see ``OFFICIAL_OFFSET``); ``ELoFTRMatcher`` maps
them to original-image pixels.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .base import COMMON_CONF, Matcher
from .classical import to_grey
from .resize import resize_to, target_size
from .types import Matches
from .weights import WeightsSpec, load_strict, read_state_dict, strip_prefix

# Official outputs are cell origin * 8 + (pixel in cell - 3.5): true pixel index - 3.5.
OFFICIAL_OFFSET = 3.5

MODEL_CONF: dict[str, Any] = {
    "input": "grey",  # what layer 0 sees: "grey" (official) or "orientation" (see below)
    "block_dims": (64, 128, 256),  # channels at 1/2, 1/4, 1/8
    "stage_blocks": (1, 2, 4, 14),  # RepVGG blocks in layers 0-3 (A1 without stage 4)
    "d_model": 256,  # coarse feature width
    "nhead": 8,  # attention heads
    "layers": ("self", "cross") * 4,
    "pool_size": 4,  # aggregation of queries (depthwise conv) and keys/values (max pool)
    "npe": (832, 832, 832, 832),  # RoPE (train_h, train_w, test_h, test_w): positions * train/test
    "leaky": 0.01,  # slope of the transformer MLP and FPN activations
    "temperature": 0.1,  # dual-softmax temperature
    "border_rm": 2,  # coarse cells removed at the (valid) border
    "fine_window": 8,  # pixels per coarse cell at full resolution
    "fine_slice": 8,  # channels kept for the stage-2 sub-pixel regression
    "regress_temperature": 10.0,  # softmax temperature of the stage-2 logits
}

DEFAULT_CONF: dict[str, Any] = {
    **COMMON_CONF,
    "resize_max": 832,  # longest edge the network sees (the paper's evaluation); upscales too
    "match_threshold": 0.1,  # coarse confidence threshold (MatchAnything default; >= 0.01)
    "mutual": False,  # mutual-nearest check on the coarse matrix (MatchAnything: off)
    "fuse_repvgg": True,  # fold RepVGG branches into single convolutions at load time
    "bf16": False,  # bfloat16 autocast (1.5x faster with native CPU bf16, less precise: README)
    "weights": None,  # explicit checkpoint path (else $MATCHANYTHING_ELOFTR_WEIGHTS, cache)
    "model": None,  # architecture overrides on top of the checkpoint's stored conf (or MODEL_CONF)
}

# Coarse matches refined at once by ``ELoFTR.forward`` (each holds a 64 x 100 similarity).
FINE_CHUNK = 1024

# The matcher's lowest coarse threshold: above it, a cell of image 0 has at most 100
# candidates (its row softmax sums to 1), which bounds the matches the fine stage refines.
MIN_COARSE_THRESHOLD = 0.01

# Safetensors metadata key holding the architecture of a model trained by ``pretrain``.
CONF_METADATA_KEY = "eloftr_conf"

WEIGHTS = WeightsSpec(
    filename="matchanything_eloftr.ckpt",
    env_var="MATCHANYTHING_ELOFTR_WEIGHTS",
    published=(
        "the MatchAnything release (weights.zip linked from the README of "
        "github.com/zju3dv/MatchAnything, file weights/matchanything_eloftr.ckpt; also used by "
        "the Hugging Face space LittleFrog/MatchAnything) or the state-dict mirror "
        "vismatch/matchanything-eloftr on the Hugging Face hub"
    ),
)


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
        kernel, bias = _fold_bn(conv.weight, self.rbr_dense.bn)
        kernel_1x1, bias_1x1 = _fold_bn(self.rbr_1x1.conv.weight, self.rbr_1x1.bn)
        kernel = kernel + F.pad(kernel_1x1, [1, 1, 1, 1])
        bias = bias + bias_1x1
        if self.rbr_identity is not None:
            identity = torch.zeros_like(conv.weight)
            identity[torch.arange(conv.in_channels), torch.arange(conv.in_channels), 1, 1] = 1.0
            kernel_id, bias_id = _fold_bn(identity, self.rbr_identity)
            kernel, bias = kernel + kernel_id, bias + bias_id
        self.fused = _conv_of(kernel, bias, conv.stride, 1)
        self.rbr_dense = self.rbr_1x1 = self.rbr_identity = None


def _conv_bn(in_channels, out_channels, kernel, stride, padding) -> nn.Sequential:
    block = nn.Sequential()
    block.add_module(
        "conv", nn.Conv2d(in_channels, out_channels, kernel, stride, padding, bias=False)
    )
    block.add_module("bn", nn.BatchNorm2d(out_channels))
    return block


def _fold_bn(kernel: torch.Tensor, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    std = (bn.running_var + bn.eps).sqrt()
    scale = bn.weight / std
    return kernel * scale.reshape(-1, 1, 1, 1), bn.bias - bn.running_mean * scale


@torch.no_grad()
def _conv_of(kernel: torch.Tensor, bias: torch.Tensor, stride, padding) -> nn.Conv2d:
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


INPUT_LAYERS = {"grey": (nn.Identity, 1), "orientation": (OrientationField, 3)}


class Backbone(nn.Module):
    """RepVGG stages: returns features at 1/8 (coarse), 1/4 and 1/2."""

    def __init__(self, conf: dict):
        super().__init__()
        if conf["input"] not in INPUT_LAYERS:
            raise ValueError(f"unknown input {conf['input']!r}; known: {sorted(INPUT_LAYERS)}")
        layer, channels = INPUT_LAYERS[conf["input"]]
        dims, blocks = conf["block_dims"], conf["stage_blocks"]
        self.input = layer()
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


def rope_tables(
    height: int, width: int, dim: int, npe, device
) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin (height, width, dim) of the rotary encoding, rounded to float16 as the
    official tables are. Channel pair p rotates by position * 10000^(-(p // 2) / (dim / 4)),
    the position being the 1-based row for even p and the 1-based column for odd p."""
    rows = torch.arange(1, height + 1, dtype=torch.float32, device=device) * (npe[0] / npe[2])
    cols = torch.arange(1, width + 1, dtype=torch.float32, device=device) * (npe[1] / npe[3])
    frequencies = torch.exp(
        torch.arange(dim // 4, dtype=torch.float32, device=device)
        * (-math.log(10000.0) / (dim // 4))
    )
    angles = torch.empty(height, width, dim // 2, device=device)
    angles[..., 0::2] = rows[:, None, None] * frequencies
    angles[..., 1::2] = cols[None, :, None] * frequencies
    angles = angles.repeat_interleave(2, dim=-1)
    return angles.cos().half().float(), angles.sin().half().float()


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate channel pairs (2k, 2k+1) of x (N, H, W, C) by the tabled angles."""
    pairs = x.unflatten(-1, (-1, 2))
    rotated = torch.stack((-pairs[..., 1], pairs[..., 0]), dim=-1).flatten(-2)
    return x * cos + rotated * sin


class AggregatedAttentionLayer(nn.Module):
    """One encoder layer: queries pooled by a strided depthwise conv, keys/values by max
    pooling, full attention on the pooled grids, upsampled message, MLP, residual."""

    def __init__(self, conf: dict, rope: bool):
        super().__init__()
        d, pool = conf["d_model"], conf["pool_size"]
        self.nhead, self.pool, self.rope, self.npe = conf["nhead"], pool, rope, conf["npe"]
        self.aggregate = nn.Conv2d(d, d, pool, stride=pool, groups=d, bias=False)
        self.q_proj = nn.Linear(d, d, bias=False)
        self.k_proj = nn.Linear(d, d, bias=False)
        self.v_proj = nn.Linear(d, d, bias=False)
        self.merge = nn.Linear(d, d, bias=False)
        self.mlp = nn.Sequential(
            nn.Linear(2 * d, 2 * d, bias=False),
            nn.LeakyReLU(conf["leaky"]),
            nn.Linear(2 * d, d, bias=False),
        )
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        """x (N, C, H, W) attends to source (N, C, H', W'); returns the updated x."""
        n, c, h, w = x.shape
        query = self.norm1(self.aggregate(x).permute(0, 2, 3, 1))  # (N, h/4, w/4, C)
        pooled = self.norm1(F.max_pool2d(source, self.pool, self.pool).permute(0, 2, 3, 1))
        q, k, v = self.q_proj(query), self.k_proj(pooled), self.v_proj(pooled)
        if self.rope:
            cos, sin = rope_tables(q.shape[1], q.shape[2], c, self.npe, x.device)
            q, k = apply_rope(q, cos, sin), apply_rope(k, cos, sin)
        grid_h, grid_w = q.shape[1:3]
        q, k, v = (t.reshape(n, -1, self.nhead, c // self.nhead).transpose(1, 2) for t in (q, k, v))
        message = F.scaled_dot_product_attention(q, k, v)  # softmax(QK^T / sqrt(C / heads)) V
        message = self.merge(message.transpose(1, 2).reshape(n, grid_h, grid_w, c))
        message = F.interpolate(
            message.permute(0, 3, 1, 2),
            scale_factor=self.pool,
            mode="bilinear",
            align_corners=False,
        )
        message = self.mlp(torch.cat([x, message], dim=1).permute(0, 2, 3, 1))
        return x + self.norm2(message).permute(0, 3, 1, 2)


class CoarseTransformer(nn.Module):
    def __init__(self, conf: dict):
        super().__init__()
        self.kinds = conf["layers"]
        self.layers = nn.ModuleList(
            AggregatedAttentionLayer(conf, rope=k == "self") for k in self.kinds
        )

    def forward(self, feat0: torch.Tensor, feat1: torch.Tensor):
        """(N, C, H, W) features of both images -> transformed features, same shapes.
        In a cross layer image 1 attends to the already updated image-0 features."""
        for kind, layer in zip(self.kinds, self.layers, strict=True):
            if kind == "self":
                feat0, feat1 = layer(feat0, feat0), layer(feat1, feat1)
            else:
                feat0 = layer(feat0, feat1)
                feat1 = layer(feat1, feat0)
        return feat0, feat1


class FinePreprocess(nn.Module):
    """FPN from the transformed 1/8 features and the backbone's 1/4 and 1/2 maps up to
    full resolution, 64 channels."""

    def __init__(self, conf: dict):
        super().__init__()
        d1, d2, d3 = conf["block_dims"]
        self.layer3_outconv = nn.Conv2d(d3, d3, 1, bias=False)
        self.layer2_outconv = nn.Conv2d(d2, d3, 1, bias=False)
        self.layer2_outconv2 = _refine(d3, d2, conf["leaky"])
        self.layer1_outconv = nn.Conv2d(d1, d2, 1, bias=False)
        self.layer1_outconv2 = _refine(d2, d1, conf["leaky"])

    def forward(self, coarse: torch.Tensor, x2: torch.Tensor, x1: torch.Tensor) -> torch.Tensor:
        up = self.layer3_outconv(coarse)
        up = F.interpolate(up, scale_factor=2.0, mode="bilinear", align_corners=False)
        up = self.layer2_outconv2(self.layer2_outconv(x2) + up)
        up = F.interpolate(up, scale_factor=2.0, mode="bilinear", align_corners=False)
        up = self.layer1_outconv2(self.layer1_outconv(x1) + up)
        return F.interpolate(up, scale_factor=2.0, mode="bilinear", align_corners=False)


def _refine(channels: int, out_channels: int, leaky: float) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(channels, channels, 3, padding=1, bias=False),
        nn.BatchNorm2d(channels),
        nn.LeakyReLU(leaky),
        nn.Conv2d(channels, out_channels, 3, padding=1, bias=False),
    )


class ELoFTR(nn.Module):
    """The network. ``forward`` maps two grey images to matches in network-input pixels
    (official convention: pixel index - 3.5)."""

    def __init__(self, conf: dict | None = None):
        super().__init__()
        self.conf = {**MODEL_CONF, **(conf or {})}
        self.backbone = Backbone(self.conf)
        self.loftr_coarse = CoarseTransformer(self.conf)
        self.fine_preprocess = FinePreprocess(self.conf)

    def fuse(self) -> ELoFTR:
        """Fold every RepVGG block into one convolution and the FPN's batch norms into the
        convolutions before them (call after loading weights; exact in eval mode), and store
        convolutions channels-last, which oneDNN runs faster on CPU."""
        for module in self.modules():
            if isinstance(module, RepVGGBlock) and module.fused is None:
                module.fuse()
        for refine in (self.fine_preprocess.layer2_outconv2, self.fine_preprocess.layer1_outconv2):
            if isinstance(refine[1], nn.BatchNorm2d):
                conv = refine[0]
                kernel, bias = _fold_bn(conv.weight, refine[1])
                refine[0], refine[1] = (
                    _conv_of(kernel, bias, conv.stride, conv.padding),
                    nn.Identity(),
                )
        return self.to(memory_format=torch.channels_last)

    def forward(
        self,
        image0: torch.Tensor,
        image1: torch.Tensor,
        threshold: float = 0.1,
        mask0: torch.Tensor | None = None,
        mask1: torch.Tensor | None = None,
        mutual: bool = False,
    ) -> dict[str, torch.Tensor]:
        """Match one pair.

        Args:
            image0, image1: (1, 1, H, W) grey in [0, 1], H and W multiples of 32.
            threshold: coarse confidence threshold.
            mask0, mask1: optional (1, H/8, W/8) bool, True on valid (unpadded) cells.
            mutual: keep only mutual nearest neighbours of the coarse matrix.

        Returns:
            b_ids, i_ids, j_ids (M,); mkpts0_c, mkpts1_c, stage1_mkpts0, stage1_mkpts1,
            subpix_offset, mkpts0_f, mkpts1_f (M, 2); mconf (M,). The fine stage runs on
            FINE_CHUNK matches at a time, so memory does not grow with its M x 64 x 100
            similarity.
        """
        for image in (image0, image1):
            if (
                image.ndim != 4
                or image.shape[:2] != (1, 1)
                or image.shape[2] % 32
                or image.shape[3] % 32
            ):
                raise ValueError(
                    f"expected (1, 1, H, W) with H, W multiples of 32, got {tuple(image.shape)}"
                )
        if not 0 < threshold <= 1:
            raise ValueError(f"the coarse threshold must be in (0, 1], got {threshold}")
        c0, c1, fine0, fine1 = self.encode(image0, image1, mask0, mask1)
        # Matching always in float32: under bf16 autocast its softmaxes move matches.
        with torch.autocast(c0.device.type, enabled=False):
            features = (t.float() for t in (c0, c1, fine0, fine1))
            return self._match_features(*features, threshold, mask0, mask1, mutual)

    def _match_features(self, c0, c1, fine0, fine1, threshold, mask0, mask1, mutual):
        """Coarse matches of the encoded features, refined by the fine stage in chunks."""
        out = coarse_matching(c0, c1, self.conf, threshold, mask0, mask1, mutual)
        fine = []
        for start in range(0, max(len(out["i_ids"]), 1), FINE_CHUNK):
            chunk = {key: value[start : start + FINE_CHUNK] for key, value in out.items()}
            win0, win1 = fine_windows(fine0, fine1, chunk, self.conf["fine_window"])
            result = fine_matching(win0, win1, chunk, self.conf)
            del result["conf_matrix_f"]
            fine.append(result)
        out.update({key: torch.cat([part[key] for part in fine]) for key in fine[0]})
        return out

    def encode(self, image0, image1, mask0=None, mask1=None):
        """Coarse and fine features of a batch of pairs.

        Args:
            image0, image1: (N, 1, H, W) grey in [0, 1], H and W multiples of 32.
            mask0, mask1: optional (1, H/8, W/8) bool valid cells (batch 1 only).

        Returns:
            c0, c1 (N, C, H/8, W/8) transformed coarse features; fine0, fine1
            (N, block_dims[0], H, W) fine features.
        """
        if image0.shape == image1.shape:
            coarse, x2, x1 = self.backbone(torch.cat([image0, image1]))
            (c0, c1), (x2_0, x2_1), (x1_0, x1_1) = coarse.chunk(2), x2.chunk(2), x1.chunk(2)
        else:
            c0, x2_0, x1_0 = self.backbone(image0)
            c1, x2_1, x1_1 = self.backbone(image1)
        c0, c1 = self._transform(c0, c1, mask0, mask1)
        c0, c1 = (torch.nan_to_num(c, nan=0.0) for c in (c0, c1))
        scale = math.sqrt(c0.shape[1])
        if c0.shape == c1.shape and x2_0.shape == x2_1.shape:
            fine0, fine1 = self.fine_preprocess(
                torch.cat([c0, c1]) / scale, torch.cat([x2_0, x2_1]), torch.cat([x1_0, x1_1])
            ).chunk(2)
        else:
            fine0 = self.fine_preprocess(c0 / scale, x2_0, x1_0)
            fine1 = self.fine_preprocess(c1 / scale, x2_1, x1_1)
        return c0, c1, fine0, fine1

    def supervised(
        self,
        image0: torch.Tensor,
        image1: torch.Tensor,
        b_ids: torch.Tensor,
        i_ids: torch.Tensor,
        j_ids: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """The training pass: the full coarse confidence and the fine stage run on given
        (ground-truth) coarse matches instead of thresholded ones.

        Args:
            image0, image1: (N, 1, H, W) grey in [0, 1], H and W multiples of 32.
            b_ids, i_ids, j_ids: (M,) pair index, image-0 cell and image-1 cell.

        Returns:
            conf_matrix (N, L0, L1) and the outputs of ``fine_matching`` for the M matches.
        """
        c0, c1, fine0, fine1 = self.encode(image0, image1)
        width0, width1 = c0.shape[3], c1.shape[3]
        step = self.conf["fine_window"]
        coarse = {
            "conf_matrix": coarse_confidence(c0, c1, self.conf["temperature"]),
            "b_ids": b_ids,
            "i_ids": i_ids,
            "j_ids": j_ids,
            "mkpts0_c": cell_origins(i_ids, width0, step),
            "mkpts1_c": cell_origins(j_ids, width1, step),
        }
        win0, win1 = fine_windows(fine0, fine1, coarse, step)
        return {**coarse, **fine_matching(win0, win1, coarse, self.conf)}

    def _transform(self, c0, c1, mask0, mask1):
        """The coarse transformer, on each image's valid cells cropped to multiples of the
        pool size when masks are given (then padded back with zeros)."""
        if mask0 is None or mask1 is None:
            return self.loftr_coarse(c0, c1)
        pool = self.conf["pool_size"]
        crops = []
        for mask in (mask0, mask1):
            rows = int(mask[0].any(dim=1).sum()) // pool * pool
            cols = int(mask[0].any(dim=0).sum()) // pool * pool
            crops.append((rows, cols))
        t0, t1 = self.loftr_coarse(
            c0[..., : crops[0][0], : crops[0][1]], c1[..., : crops[1][0], : crops[1][1]]
        )
        out0, out1 = torch.zeros_like(c0), torch.zeros_like(c1)
        out0[..., : crops[0][0], : crops[0][1]] = t0
        out1[..., : crops[1][0], : crops[1][1]] = t1
        return out0, out1


def coarse_similarity(f0: torch.Tensor, f1: torch.Tensor, temperature: float) -> torch.Tensor:
    """(..., L0, L1) float32 logits f0 f1^T / (C temperature) of (..., L, C) features (the
    official f / sqrt(C) on both sides, then / temperature, in one scale)."""
    return ((f0 * (1.0 / (f0.shape[-1] * temperature))) @ f1.transpose(-1, -2)).float()


def coarse_confidence(feat0, feat1, temperature: float) -> torch.Tensor:
    """Dual-softmax confidence (N, L0, L1) of (N, C, H, W) coarse features (training)."""
    f0, f1 = (f.flatten(2).transpose(1, 2) for f in (feat0, feat1))
    similarity = coarse_similarity(f0, f1, temperature)
    return similarity.softmax(dim=1) * similarity.softmax(dim=2)


# Entries of the coarse similarity computed at once by ``dual_softmax_above`` (a block of
# rows): small enough to stay in cache, large enough to keep the per-block overhead low.
COARSE_BLOCK = 2**18


# A column sum of exp(S - max S) below this sends ``dual_softmax_above`` to the exact
# log-sum-exp passes: what underflow drops from it (entries under 1e-38 each) is then no
# longer negligible.
TINY_SUM = 1e-20


@torch.no_grad()
def dual_softmax_above(f0: torch.Tensor, f1: torch.Tensor, temperature: float, threshold: float):
    """Row-major (i, j, confidence) of the entries of the dual-softmax matrix of (L0, C) and
    (L1, C) features that exceed ``threshold`` in (0, 1]: ``coarse_confidence`` thresholded,
    without ever holding the L0 x L1 matrix.

    One pass over blocks of rows of the similarity S: the row maxima, exp(S - row max) in
    place and its row sums; the candidates, entries whose row softmax exceeds the threshold
    (a superset: the column softmax is at most 1); the column sums of exp(S - max S so far),
    rescaled whenever the maximum grows. The candidates' column softmax follows at the end.
    A column whose sum underflows (one far below the best similarity; on real images
    similarities span under 30) sends the pair to the exact ``_dual_softmax_above_lse``."""
    rows = max(1, COARSE_BLOCK // len(f1))
    top = -math.inf
    col_sum = torch.zeros(1, len(f1), device=f0.device)
    found = []
    for start in range(0, len(f0), rows):
        similarity = coarse_similarity(f0[start : start + rows], f1, temperature)
        row_max = similarity.amax(dim=1, keepdim=True)
        exp = similarity.sub_(row_max).exp_()
        row_sum = exp.sum(dim=1, keepdim=True)
        i, j = torch.where(exp > threshold * row_sum)
        found.append((i + start, j, exp[i, j], row_sum[i, 0], row_max[i, 0]))
        block_top = float(row_max.max())
        if block_top > top:
            col_sum *= math.exp(top - block_top)
            top = block_top
        col_sum += (row_max - top).exp().T @ exp
    if float(col_sum.min()) < TINY_SUM:
        return _dual_softmax_above_lse(f0, f1, temperature, threshold)
    i, j, value, row_sum, row_max = (torch.cat(parts) for parts in zip(*found, strict=True))
    confidence = (value / row_sum) * (value * (row_max - top).exp() / col_sum[0, j])
    keep = confidence > threshold
    return i[keep], j[keep], confidence[keep]


def _dual_softmax_above_lse(f0, f1, temperature: float, threshold: float):
    """``dual_softmax_above`` in two passes over blocks of rows, for any spread of the
    similarity: each row's and column's log-sum-exp first, then the entries whose row
    softmax and then whose confidence exp(2 S - row lse - column lse) exceed the threshold."""
    rows = max(1, COARSE_BLOCK // len(f1))
    blocks = range(0, len(f0), rows)
    row_lse = torch.empty(len(f0), device=f0.device)
    col_lse = torch.full((len(f1),), -math.inf, device=f0.device)
    for start in blocks:
        similarity = coarse_similarity(f0[start : start + rows], f1, temperature)
        row_lse[start : start + rows] = similarity.logsumexp(dim=1)
        col_lse = torch.logaddexp(col_lse, similarity.logsumexp(dim=0))
    log_threshold = math.log(threshold)
    found = []
    for start in blocks:
        similarity = coarse_similarity(f0[start : start + rows], f1, temperature)
        i, j = torch.where(similarity > row_lse[start : start + rows, None] + log_threshold)
        log_confidence = 2 * similarity[i, j] - row_lse[i + start] - col_lse[j]
        keep = log_confidence > log_threshold
        found.append((i[keep] + start, j[keep], log_confidence[keep].exp()))
    return tuple(torch.cat(parts) for parts in zip(*found, strict=True))


def cell_origins(ids: torch.Tensor, width: int, step: int) -> torch.Tensor:
    """(M, 2) float (x, y) of coarse cells ``ids`` of a grid ``width`` cells wide, times
    ``step`` (the official coarse keypoint: no half-cell centring)."""
    return (
        torch.stack([ids % width, torch.div(ids, width, rounding_mode="floor")], 1) * step
    ).float()


def coarse_matching(feat0, feat1, conf, threshold, mask0=None, mask1=None, mutual=False) -> dict:
    """Dual-softmax matching of (1, C, H, W) coarse features over their valid cells: entries
    above ``threshold``, ``border_rm`` cells inside the valid extent, optionally mutual
    nearest neighbours of the whole matrix."""
    h0, w0 = feat0.shape[2:]
    h1, w1 = feat1.shape[2:]
    cells0, cells1 = (
        torch.arange(h * w, device=feat0.device) if mask is None else torch.where(mask.flatten())[0]
        for mask, h, w in ((mask0, h0, w0), (mask1, h1, w1))
    )
    f0, f1 = (f[0].flatten(1).T[cells] for f, cells in ((feat0, cells0), (feat1, cells1)))
    i, j, confidence = dual_softmax_above(f0, f1, conf["temperature"], threshold)
    keep = torch.ones_like(confidence, dtype=torch.bool)
    if mutual:  # a row's (column's) best entry above the threshold is among the candidates
        best = [
            confidence.new_full((len(cells),), -1.0).scatter_reduce(0, ids, confidence, "amax")
            for cells, ids in ((cells0, i), (cells1, j))
        ]
        keep = (confidence == best[0][i]) & (confidence == best[1][j])
    i_ids, j_ids = cells0[i], cells1[j]
    keep &= _inside_border(h0, w0, mask0, conf["border_rm"], feat0.device).flatten()[i_ids]
    keep &= _inside_border(h1, w1, mask1, conf["border_rm"], feat0.device).flatten()[j_ids]
    i_ids, j_ids = i_ids[keep], j_ids[keep]
    step = conf["fine_window"]
    return {
        "b_ids": torch.zeros_like(i_ids),
        "i_ids": i_ids,
        "j_ids": j_ids,
        "mkpts0_c": cell_origins(i_ids, w0, step),
        "mkpts1_c": cell_origins(j_ids, w1, step),
        "mconf": confidence[keep],
    }


def _inside_border(h: int, w: int, mask, border: int, device) -> torch.Tensor:
    """(h, w) bool: cells at least ``border`` cells inside the valid extent."""
    rows = int(mask[0].any(dim=1).sum()) if mask is not None else h
    cols = int(mask[0].any(dim=0).sum()) if mask is not None else w
    inside = torch.zeros(h, w, dtype=torch.bool, device=device)
    inside[border : rows - border, border : cols - border] = True
    return inside


def fine_windows(fine0, fine1, coarse: dict, window: int):
    """Per coarse match (of pair ``b_ids``), image 0's window x window pixels of its cell
    (M, window^2, C) and image 1's cell with a one-pixel ring, zero outside the image
    (M, (window + 2)^2, C), row-major. Only the matched cells are gathered."""
    pair = coarse["b_ids"][:, None, None]

    def gather(feature, cells, size, pad):
        width = feature.shape[3] // window
        feature = F.pad(feature, (pad, pad, pad, pad))  # (N, C, H + 2 pad, W + 2 pad)
        offsets = torch.arange(size, device=feature.device)
        rows = torch.div(cells, width, rounding_mode="floor")[:, None] * window + offsets
        cols = (cells % width)[:, None] * window + offsets
        patches = feature.permute(0, 2, 3, 1)[pair, rows[:, :, None], cols[:, None, :]]
        return patches.flatten(1, 2)  # (M, size^2, C)

    return (
        gather(fine0, coarse["i_ids"], window, 0),
        gather(fine1, coarse["j_ids"], window + 2, 1),
    )


def fine_matching(win0: torch.Tensor, win1: torch.Tensor, coarse: dict, conf: dict) -> dict:
    """Two-stage refinement of the coarse matches.

    Stage 1: dual softmax between the first C - slice channels of the two windows, best
    pair in image 1's inner window (``conf_matrix_f`` (M, w^2, w^2): image-0 window pixel
    vs image-1 inner-window pixel). Stage 2: the last ``slice`` channels of image 0's
    chosen pixel against image 1's window; soft-argmax over the 3x3 block one pixel up-left
    of the stage-1 pixel (index -1 wraps, as in the official code); offset added to image 1.
    """
    m, cells, c = win0.shape
    window = conf["fine_window"]
    ring = window + 2
    if m == 0:
        empty = win0.new_zeros((0, 2))
        return {
            "conf_matrix_f": win0.new_zeros((0, cells, cells)),
            "stage1_mkpts0": empty,
            "stage1_mkpts1": empty,
            "subpix_offset": empty,
            "mkpts0_f": empty,
            "mkpts1_f": empty,
        }
    split = c - conf["fine_slice"]
    f0, f1 = win0[..., :split] / math.sqrt(c), win1[..., :split] / math.sqrt(c)
    similarity = torch.einsum("mlc,mrc->mlr", f0, f1)
    confidence = similarity.softmax(dim=1) * similarity.softmax(dim=2)
    inner = confidence.reshape(m, cells, ring, ring)[:, :, 1:-1, 1:-1].reshape(m, -1)
    best = inner.argmax(dim=1)
    left, right = torch.div(best, cells, rounding_mode="floor"), best % cells
    half = (window - 1) / 2  # 3.5: cell-relative offset of the official convention
    grid = torch.stack(
        [
            torch.arange(cells) % window,
            torch.div(torch.arange(cells), window, rounding_mode="floor"),
        ],
        1,
    )
    grid = grid.to(win0.device).float() - half
    stage1_0 = coarse["mkpts0_c"] + grid[left]
    stage1_1 = coarse["mkpts1_c"] + grid[right]

    chosen = win0[torch.arange(m), left, split:]  # (M, slice)
    logits = torch.einsum("mc,mrc->mr", chosen, win1[..., split:]) / math.sqrt(conf["fine_slice"])
    logits = logits.reshape(m, ring, ring)
    steps = torch.tensor([-1, 0, 1], device=win0.device)
    rows = torch.div(right, window, rounding_mode="floor")[:, None] + steps  # may be -1: wraps
    cols = (right % window)[:, None] + steps
    block = logits[torch.arange(m)[:, None, None], rows[:, :, None] % ring, cols[:, None, :] % ring]
    weights = (block.reshape(m, 9) / conf["regress_temperature"]).softmax(dim=1).reshape(m, 3, 3)
    offset = torch.stack(
        [(weights.sum(dim=1) * steps).sum(dim=1), (weights.sum(dim=2) * steps).sum(dim=1)], dim=1
    ).float()
    return {
        "conf_matrix_f": inner.reshape(m, cells, cells),
        "stage1_mkpts0": stage1_0,
        "stage1_mkpts1": stage1_1,
        "subpix_offset": offset,
        "mkpts0_f": stage1_0,
        "mkpts1_f": stage1_1 + offset,
    }


def stored_conf(path) -> dict[str, Any]:
    """The architecture a safetensors checkpoint records in its metadata ({} if none)."""
    if str(path).endswith(".safetensors"):
        from safetensors import safe_open

        with safe_open(str(path), "pt") as handle:
            text = (handle.metadata() or {}).get(CONF_METADATA_KEY)
        return json.loads(text) if text else {}
    return {}


def build_model(
    weights: str | None = None, fuse: bool = True, model_conf: dict | None = None
) -> ELoFTR:
    """The network with a checkpoint (located via ``WEIGHTS``) loaded strictly: the
    official one, or one of ours whose architecture is stored in it, updated by
    ``model_conf``."""
    path = WEIGHTS.locate(weights)
    model = ELoFTR({**stored_conf(path), **(model_conf or {})})
    load_strict(model, read_state_dict(path), strip_prefix("matcher."), path.name)
    model.eval()
    return model.fuse() if fuse else model


class ELoFTRMatcher(Matcher):
    """MatchAnything-ELoFTR behind the common interface (weights needed)."""

    DEFAULT_CONF = DEFAULT_CONF

    def __init__(self, **overrides: Any):
        super().__init__(**overrides)
        self.model = build_model(self.conf["weights"], self.conf["fuse_repvgg"], self.conf["model"])

    def _match(self, image0: np.ndarray, image1: np.ndarray) -> Matches:
        """Resize to ``resize_max`` (up or down), pad to multiples of 32 with masks, run the
        network, map its coordinates back to original pixels."""
        prepared = [self._prepare(image) for image in (image0, image1)]
        with (
            torch.inference_mode(),
            torch.autocast("cpu", torch.bfloat16, enabled=self.conf["bf16"]),
        ):
            out = self.model(
                prepared[0][0],
                prepared[1][0],
                max(float(self.conf["match_threshold"]), MIN_COARSE_THRESHOLD),
                prepared[0][1],
                prepared[1][1],
                bool(self.conf["mutual"]),
            )
        points = [
            out[key].float().cpu().numpy() + OFFICIAL_OFFSET for key in ("mkpts0_f", "mkpts1_f")
        ]
        return Matches(
            prepared[0][2].to_original(points[0]),
            prepared[1][2].to_original(points[1]),
            out["mconf"].float().cpu().numpy(),
        )

    def _prepare(self, image: np.ndarray):
        grey = to_grey(image)
        height, width = grey.shape
        resized = resize_to(grey, target_size(width, height, self.conf["resize_max"], upscale=True))
        h, w = resized.image.shape
        padded_h, padded_w = -(-h // 32) * 32, -(-w // 32) * 32
        tensor = torch.zeros(1, 1, padded_h, padded_w)
        tensor[0, 0, :h, :w] = torch.from_numpy(resized.image.astype(np.float32) / 255.0)
        mask = None
        if (padded_h, padded_w) != (h, w):
            mask = torch.zeros(1, padded_h // 8, padded_w // 8, dtype=torch.bool)
            mask[0, : -(-h // 8), : -(-w // 8)] = True
        return tensor, mask, resized
