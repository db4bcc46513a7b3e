"""MatchAnything's "threshold_balanced" match sampling from a dense warp, with a
memory-bounded density estimate.

The official code draws 4 x num candidates with probability proportional to the
certainty clipped to 1 above a threshold, estimates each candidate's density among the
others with a Gaussian kernel over the 4-D match vectors, and draws num of them with
probability 1 / (density + 1) (almost never those with fewer than 10 neighbours). Its
density builds the full N x N distance matrix (20,000^2 floats, 1.6 GB, twice over for the
exponential); ``kernel_density`` computes the same sums in row blocks.
"""

from __future__ import annotations

import torch

EXPANSION = 4  # candidates drawn per requested match
KERNEL_STD = 0.1  # Gaussian kernel width, in normalised coordinates
MIN_DENSITY = 10.0  # candidates with a lower density are (almost) never kept
RARE_WEIGHT = 1e-7  # their weight
BLOCK_ROWS = 512  # rows of the distance matrix held at once
# Exponents are clamped here: exp(-80) ~ 2e-35 is still a normal float, and far smaller
# terms would be denormals, which are ten times slower to compute on x86 (and negligible).
MIN_EXPONENT = -80.0


def kernel_density(
    points: torch.Tensor, std: float = KERNEL_STD, block: int = BLOCK_ROWS
) -> torch.Tensor:
    """(N, D) -> (N,): sum_j exp(-|p_i - p_j|^2 / (2 std^2)), self included, computed
    ``block`` rows at a time (memory block x N instead of N x N)."""
    density = torch.empty(len(points), dtype=points.dtype, device=points.device)
    for start in range(0, len(points), block):
        squared = torch.cdist(points[start : start + block], points).square_()
        exponent = squared.mul_(-0.5 / std**2).clamp_(min=MIN_EXPONENT)
        density[start : start + block] = exponent.exp_().sum(dim=1)
    return density


def threshold_balanced(
    warp: torch.Tensor,
    certainty: torch.Tensor,
    num: int,
    threshold: float = 0.05,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Indices into the flattened grid of ``certainty`` of up to ``num`` sampled matches.

    Args:
        warp: (H, W, 4) match vectors (x_A, y_A, x_B, y_B), normalised.
        certainty: (H, W) in [0, 1].
        num: matches wanted.
        threshold: certainties above it count as 1 for the first draw.
        generator: random source (the global one when None).

    Unlike the official code, which returns a single match when fewer than 4 x num grid
    cells have a non-zero certainty, the candidates are then all such cells.
    """
    weights = certainty.reshape(-1).clone()
    weights[weights > threshold] = 1.0
    nonzero = int((weights > 0).sum())
    if nonzero == 0:
        return torch.zeros(0, dtype=torch.long, device=certainty.device)
    candidates = torch.multinomial(
        weights, min(EXPANSION * num, nonzero), replacement=False, generator=generator
    )
    density = kernel_density(warp.reshape(-1, 4)[candidates])
    balance = 1 / (density + 1)
    balance[density < MIN_DENSITY] = RARE_WEIGHT
    chosen = torch.multinomial(
        balance, min(num, len(candidates)), replacement=False, generator=generator
    )
    return candidates[chosen]
