"""Ground truth for ELoFTR's losses from dense flows (as in LoFTR/ELoFTR supervision).

Coarse: a cell i of image 0 matches the cell j of image 1 holding the flow of i's
representative pixel (its centre pixel, else the valid pixel nearest the centre, so
sparse video tracks count too), kept when the representative of j flows back into i.
Fine: for each such (i, j), every pixel of i's 8x8 window whose flow lands in j's 8x8
window is a positive of the stage-1 matrix; stage 2 regresses the chosen image-0 pixel's
flow relative to the chosen image-1 pixel.
"""

from __future__ import annotations

import numpy as np
import torch


def cell_targets(flow: np.ndarray, step: int) -> np.ndarray:
    """(h * w,) int64: the image-1 cell of each image-0 cell (-1 when none), for a flow
    (H, W, 2) into an image of the same size, h = H / step, w = W / step."""
    height, width = flow.shape[:2]
    h, w = height // step, width // step
    cells = flow[: h * step, : w * step].reshape(h, step, w, step, 2).transpose(0, 2, 1, 3, 4)
    cells = cells.reshape(h * w, step * step, 2)
    offsets = np.arange(step) - (step - 1) / 2
    distance = (offsets[:, None] ** 2 + offsets[None, :] ** 2).reshape(-1)
    valid = np.isfinite(cells).all(-1)
    best = np.where(valid, -distance[None, :], -np.inf).argmax(1)
    target = cells[np.arange(h * w), best]
    has = valid[np.arange(h * w), best]
    col = np.floor((target[:, 0] + 0.5) / step)
    row = np.floor((target[:, 1] + 0.5) / step)
    inside = has & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    return np.where(inside, row * w + col, -1).astype(np.int64)


def coarse_matches(flow0: np.ndarray, flow1: np.ndarray, step: int) -> np.ndarray:
    """(K, 2) int64 (i, j) ground-truth coarse matches, each cycle-consistent."""
    forward, backward = cell_targets(flow0, step), cell_targets(flow1, step)
    i = np.nonzero(forward >= 0)[0]
    j = forward[i]
    keep = backward[j] == i
    return np.stack([i[keep], j[keep]], 1)


def fine_targets(flow0: torch.Tensor, b_ids, i_ids, j_ids, width: int, step: int):
    """Stage-1 positives of the M coarse matches.

    Args:
        flow0: (N, H, W, 2) flows of the batch, NaN where unknown.
        width: image width in coarse cells.

    Returns:
        (M, step^2) int64: for each image-0 window pixel, the index of its target in
        image 1's step x step inner window, -1 when it lands outside or is unknown.
    """
    offsets = torch.arange(step, device=flow0.device)
    row0 = torch.div(i_ids, width, rounding_mode="floor")[:, None] * step + offsets
    col0 = (i_ids % width)[:, None] * step + offsets
    targets = flow0[b_ids[:, None, None], row0[:, :, None], col0[:, None, :]].flatten(1, 2)
    origin1 = torch.stack([j_ids % width, torch.div(j_ids, width, rounding_mode="floor")], 1)
    local = torch.round(targets) - (origin1 * step)[:, None, :]
    valid = torch.isfinite(local).all(-1) & (local >= 0).all(-1) & (local < step).all(-1)
    index = torch.where(valid, local[..., 1] * step + local[..., 0], -1.0)
    return index.nan_to_num(-1.0).long()


def flow_at(flow0: torch.Tensor, b_ids: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(M, 2) flow of pair ``b_ids`` at integer pixels ``points`` (M, 2) (x, y)."""
    x, y = points[:, 0].round().long(), points[:, 1].round().long()
    height, width = flow0.shape[1:3]
    x, y = x.clamp(0, width - 1), y.clamp(0, height - 1)
    return flow0[b_ids, y, x]
