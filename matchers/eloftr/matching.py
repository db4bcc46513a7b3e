"""ELoFTR's matching stages: the coarse dual softmax (blocked, thresholded), fine windows
around each coarse match and the two-stage fine refinement."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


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
# rows): large enough that the per-operation overhead (and, on a busy CPU, the wait for
# every thread at each operation) stays small, small enough to stay in the L3 cache.
COARSE_BLOCK = 2**20


# A column sum of exp(S - max S) below this is recomputed exactly by ``dual_softmax_above``:
# what underflow drops from it (entries under 1e-38 each) is then no longer negligible.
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
    A candidate column whose sum underflowed (all of it far below the best similarity, as
    with random weights) gets its exact log-sum-exp from one more product, of that column
    only, so the result holds for any spread of the similarity."""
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
    i, j, value, row_sum, row_max = (torch.cat(parts) for parts in zip(*found, strict=True))
    col_soft = value * (row_max - top).exp() / col_sum[0, j]
    tiny = col_sum[0, j] < TINY_SUM
    if tiny.any():
        columns, where = torch.unique(j[tiny], return_inverse=True)
        lse = _column_lse(f0, f1[columns], temperature)
        col_soft[tiny] = (value[tiny].log() + row_max[tiny] - lse[where]).exp()
    confidence = (value / row_sum) * col_soft
    keep = confidence > threshold
    return i[keep], j[keep], confidence[keep]


def _column_lse(f0: torch.Tensor, f1: torch.Tensor, temperature: float) -> torch.Tensor:
    """(L1,) log-sum-exp over the rows of the similarity, in blocks of columns."""
    columns = max(1, COARSE_BLOCK // len(f0))
    return torch.cat(
        [
            coarse_similarity(f0, f1[start : start + columns], temperature).logsumexp(dim=0)
            for start in range(0, len(f1), columns)
        ]
    )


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
    similarity = torch.bmm(f0, f1.transpose(1, 2))  # (M, w^2, ring^2); einsum is slower on CPU
    confidence = similarity.softmax(dim=1) * similarity.softmax(dim=2)
    inner = confidence.reshape(m, cells, ring, ring)[:, :, 1:-1, 1:-1].reshape(m, -1)
    best = inner.argmax(dim=1)
    left, right = torch.div(best, cells, rounding_mode="floor"), best % cells
    half = (window - 1) / 2  # 3.5: cell-relative offset of the official convention
    index = torch.arange(cells, device=win0.device)
    grid = torch.stack([index % window, torch.div(index, window, rounding_mode="floor")], 1)
    grid = grid.float() - half
    stage1_0 = coarse["mkpts0_c"] + grid[left]
    stage1_1 = coarse["mkpts1_c"] + grid[right]

    matches = torch.arange(m, device=win0.device)
    chosen = win0[matches, left, split:]  # (M, slice)
    logits = torch.einsum("mc,mrc->mr", chosen, win1[..., split:]) / math.sqrt(conf["fine_slice"])
    logits = logits.reshape(m, ring, ring)
    steps = torch.tensor([-1, 0, 1], device=win0.device)
    rows = torch.div(right, window, rounding_mode="floor")[:, None] + steps  # may be -1: wraps
    cols = (right % window)[:, None] + steps
    block = logits[matches[:, None, None], rows[:, :, None] % ring, cols[:, None, :] % ring]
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
