"""The ELoFTR network: backbone, coarse transformer with rotary encoding, FPN and the
two-stage fine matching. Pure: tensors in, a dict of new tensors out, in the official
coordinate convention ("pixel index - 3.5", ``OFFICIAL_OFFSET``)."""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .backbone import Backbone, RepVGGBlock, conv_of, fold_bn
from .matching import cell_origins, coarse_confidence, coarse_matching, fine_matching, fine_windows

# Official outputs are cell origin * 8 + (pixel in cell - 3.5): true pixel index - 3.5.
OFFICIAL_OFFSET = 3.5

MODEL_CONF: dict[str, Any] = {
    "input": "grey",  # layer 0's input: "grey" (official), "orientation", "self_similarity", "a+b"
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

# Coarse matches refined at once by ``ELoFTR.forward`` (each holds a 64 x 100 similarity).
FINE_CHUNK = 1024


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
        up = F.interpolate(self.layer2_outconv2(self._quarter(coarse, x2)), **UPSAMPLE)
        up = self.layer1_outconv2(self.layer1_outconv(x1) + up)
        return F.interpolate(up, **UPSAMPLE)

    def _quarter(self, coarse: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(self.layer3_outconv(coarse), **UPSAMPLE)
        return self.layer2_outconv(x2) + up

    def windows(self, coarse, x2, x1, batch, rows, cols) -> torch.Tensor:
        """``forward``'s output at the full-resolution pixels 8r - 1 .. 8r + 8 (rows and
        columns) around coarse cells (``rows``, ``cols``) of images ``batch`` (K,), computed
        on those windows only: (K, C1, 10, 10). Exact for cells at least two cells inside
        the map, whose windows never reach the borders of any level."""
        quarter = _crop(self._quarter(coarse, x2), batch, 2 * rows - 4, 2 * cols - 4, 10)
        up = _upsample_inner(_valid(self.layer2_outconv2, quarter))  # 1/2: 4r - 3 .. 4r + 6
        half = self.layer1_outconv(_crop(x1, batch, 4 * rows - 3, 4 * cols - 3, 10)) + up
        return _upsample_inner(_valid(self.layer1_outconv2, half))


UPSAMPLE = {"scale_factor": 2.0, "mode": "bilinear", "align_corners": False}


def _crop(x: torch.Tensor, batch, top, left, size: int) -> torch.Tensor:
    """(K, C, size, size) squares of (N, C, H, W) ``x`` at (``top``, ``left``) of images
    ``batch`` (all inside), channels-last."""
    offsets = torch.arange(size, device=x.device)
    rows, cols = top[:, None] + offsets, left[:, None] + offsets
    return x.permute(0, 2, 3, 1)[batch[:, None, None], rows[:, :, None], cols[:, None, :]].permute(
        0, 3, 1, 2
    )


def _valid(refine: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``refine`` without its convolutions' padding: each 3x3 convolution trims one pixel."""
    for layer in refine:
        is_conv = isinstance(layer, nn.Conv2d)
        x = F.conv2d(x, layer.weight, layer.bias) if is_conv else layer(x)
    return x


def _upsample_inner(x: torch.Tensor) -> torch.Tensor:
    """x2 bilinear upsampling of a (K, C, n, n) crop, less the one-pixel rim that the crop's
    edge changes: (K, C, 2n - 2, 2n - 2), exact for a crop inside the map."""
    return F.interpolate(x, **UPSAMPLE)[..., 1:-1, 1:-1]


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
                kernel, bias = fold_bn(conv.weight, refine[1])
                refine[0], refine[1] = (
                    conv_of(kernel, bias, conv.stride, conv.padding),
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
        c0, c1, levels = self._encode(image0, image1, mask0, mask1)
        # Matching always in float32: under bf16 autocast its softmaxes move matches.
        with torch.autocast(c0.device.type, enabled=False):
            out = coarse_matching(
                c0.float(), c1.float(), self.conf, threshold, mask0, mask1, mutual
            )
        windows = self._window_source(levels, out)
        fine = []
        for start in range(0, max(len(out["i_ids"]), 1), FINE_CHUNK):
            chunk = {key: value[start : start + FINE_CHUNK] for key, value in out.items()}
            win0, win1 = windows(start, chunk)
            with torch.autocast(c0.device.type, enabled=False):
                result = fine_matching(win0.float(), win1.float(), chunk, self.conf)
            del result["conf_matrix_f"]
            fine.append(result)
        out.update({key: torch.cat([part[key] for part in fine]) for key in fine[0]})
        return out

    def _window_source(self, levels, coarse: dict):
        """A function (start, chunk) -> fine windows (``fine_windows``) of the chunk of
        ``coarse`` matches from ``start``. When each image's matched cells are few (at most
        1/16 of its cells) and two cells inside its border, the FPN runs on their windows
        only; otherwise on the whole maps, once."""
        window, ring = self.conf["fine_window"], self.conf["fine_window"] + 2
        cells = []  # per image: its matched cells (batch, row, column), each match's among them
        for level, key in zip(levels, ("i_ids", "j_ids"), strict=True):
            height, width = level[0].shape[2:]
            ids, inverse = torch.unique(
                coarse["b_ids"] * height * width + coarse[key], return_inverse=True
            )
            place = (ids // (height * width), ids // width % height, ids % width)
            rows, cols = place[1:]
            inside = bool(
                ((rows >= 2) & (rows < height - 2) & (cols >= 2) & (cols < width - 2)).all()
            )
            if not inside or len(ids) * 16 > height * width:
                fine0, fine1 = self._fine_maps(levels)
                return lambda start, chunk: fine_windows(fine0, fine1, chunk, window)
            cells.append((place, inverse))
        per_cell = [
            torch.cat(
                [level[2].new_zeros(0, ring * ring, self.conf["block_dims"][0])]
                + [
                    self.fine_preprocess.windows(*level, *part).flatten(2).transpose(1, 2)
                    for part in zip(*(p.split(FINE_CHUNK // 4) for p in place), strict=True)
                ]
            )
            for level, (place, _) in zip(levels, cells, strict=True)
        ]
        inner = torch.arange(ring * ring, device=per_cell[0].device).reshape(ring, ring)
        inner = inner[1:-1, 1:-1].flatten()

        def windows(start: int, chunk: dict):
            index0, index1 = (inverse[start : start + len(chunk["i_ids"])] for _, inverse in cells)
            return per_cell[0][index0][:, inner], per_cell[1][index1]

        return windows

    def _fine_maps(self, levels):
        """Both images' full-resolution FPN maps, in one batch when their shapes agree."""
        if all(a.shape == b.shape for a, b in zip(*levels, strict=True)):
            joined = (torch.cat(pair) for pair in zip(*levels, strict=True))
            return self.fine_preprocess(*joined).chunk(2)
        return tuple(self.fine_preprocess(*level) for level in levels)

    def _encode(self, image0, image1, mask0=None, mask1=None):
        """Transformed coarse features c0, c1 (N, C, H/8, W/8) and each image's FPN inputs
        (coarse / sqrt(C), 1/4 and 1/2 backbone maps), as ``encode``."""
        if image0.shape == image1.shape:
            coarse, x2, x1 = self.backbone(torch.cat([image0, image1]))
            (c0, c1), (x2_0, x2_1), (x1_0, x1_1) = coarse.chunk(2), x2.chunk(2), x1.chunk(2)
        else:
            c0, x2_0, x1_0 = self.backbone(image0)
            c1, x2_1, x1_1 = self.backbone(image1)
        c0, c1 = self._transform(c0, c1, mask0, mask1)
        c0, c1 = (torch.nan_to_num(c, nan=0.0) for c in (c0, c1))
        scale = math.sqrt(c0.shape[1])
        return c0, c1, ((c0 / scale, x2_0, x1_0), (c1 / scale, x2_1, x1_1))

    def encode(self, image0, image1, mask0=None, mask1=None):
        """Coarse and fine features of a batch of pairs.

        Args:
            image0, image1: (N, 1, H, W) grey in [0, 1], H and W multiples of 32.
            mask0, mask1: optional (1, H/8, W/8) bool valid cells (batch 1 only).

        Returns:
            c0, c1 (N, C, H/8, W/8) transformed coarse features; fine0, fine1
            (N, block_dims[0], H, W) fine features.
        """
        c0, c1, levels = self._encode(image0, image1, mask0, mask1)
        return c0, c1, *self._fine_maps(levels)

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
