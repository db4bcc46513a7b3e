"""Model selection without the evaluation sets: registration success of trained weights on
pairs that no training step draws.

Three sets, each drawn once with a fixed seed from the training data engine at a size larger
than the training crops (the app runs larger):
- *paired, held apart*: the paired source's validation scenes (visible <-> thermal, either one
  warped) under the homography source's random warps; real modality change, no stimulus;
- *synthetic*: single training images under the same warps with a cross-modal stimulus on
  every pair (the eight generators of the long runs), a seed no run uses;
- *bi-temporal*: the pixel-aligned change-detection pairs (levir_cd, dsifn_cd: one place
  years apart) under the same warps.

Per pair: the matches, a RANSAC homography (3 px) and its error, the mean distance between
the fit and the ground-truth flow over the pixels that have one. A run with
``run.validate_every`` scores itself this way as it trains (``pretrain.train``);
``bench/model_selection.py`` compares weight files and runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import load_config
from .data import PairFactory

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "train"
PAIRED_SOURCE = CONFIGS / "tiny-paired-orientation.json"  # its paired entry and held scenes
SYNTHETIC_SOURCE = CONFIGS / "tiny-orientation-long.json"  # its eight stimuli
BITEMPORAL = (
    {"path": "images/levir_cd", "modalities": ["A", "B"]},
    {"path": "images/dsifn_cd", "modalities": ["A", "B"]},
)
RANSAC_PX = 3.0


@dataclass(frozen=True)
class Selection:
    """How the sets are drawn and matched."""

    size: int = 384  # pair side, pixels (a multiple of 32)
    pairs: int = 40  # pairs per set
    seed: int = 24681357  # of the draws, used by no training run
    threshold: float = 0.1  # coarse match threshold (the shipped model's)


def draw_sets(selection: Selection = Selection()) -> dict[str, list]:
    """{set name: [TrainPair]}, the same pairs on every call."""

    def draw(config: Path, overrides: dict, offset: int) -> list:
        data = {"crop": selection.size, **overrides.pop("data")}
        factory_config = load_config(config, {"data": data, **overrides})
        factory = PairFactory(factory_config.data, factory_config.stimulus)
        rng = np.random.default_rng([selection.seed, offset])
        return [factory(rng)[0] for _ in range(selection.pairs)]

    return {
        "paired, held apart": draw(
            PAIRED_SOURCE, {"data": {"weights": {"paired": 1.0}, "paired_split": "validation"}}, 1
        ),
        "synthetic": draw(
            SYNTHETIC_SOURCE,
            {"data": {"weights": {"homography": 1.0}}, "stimulus": {"probability": 1.0}},
            2,
        ),
        "bi-temporal": draw(
            PAIRED_SOURCE, {"data": {"weights": {"paired": 1.0}, "paired": list(BITEMPORAL)}}, 3
        ),
    }


def fit_error(pair, matches) -> float:
    """Mean distance (px) between the RANSAC homography of ``matches`` and the ground truth
    over the pixels that have one; inf when there is no fit."""
    import cv2

    if len(matches) < 4:
        return float("inf")
    H, _ = cv2.findHomography(matches.kpts0, matches.kpts1, cv2.RANSAC, RANSAC_PX)
    if H is None:
        return float("inf")
    points, targets = pair.matches(step=8)
    mapped = cv2.perspectiveTransform(points[None].astype(np.float64), H)[0]
    return float(np.mean(np.linalg.norm(mapped - targets, axis=1)))


def selection_matcher(weights: Path, selection: Selection = Selection()):
    """ELoFTR-tiny with ``weights`` as the sets are matched: their positional encoding
    scaled from the size they were trained at to the sets' size."""
    from matchers.eloftr.matcher import stored_conf
    from matchers.registry import create_matcher

    trained = stored_conf(weights).get("npe", (224,) * 4)[:2]
    return create_matcher(
        "eloftr-tiny",
        weights=str(weights),
        resize_max=selection.size,
        match_threshold=selection.threshold,
        model={"npe": (*trained, selection.size, selection.size)},
    )


def pair_results(matcher, pairs: list) -> tuple[np.ndarray, np.ndarray]:
    """(fit error px, match count) of every pair."""
    found = [matcher.match(pair.image0, pair.image1) for pair in pairs]
    errors = np.array([fit_error(p, m) for p, m in zip(pairs, found, strict=True)])
    return errors, np.array([len(m) for m in found])


def rotation_deg(pair) -> float:
    """The absolute in-plane rotation (degrees) of the pair's ground truth: that of the
    least-squares affine map of its flow."""
    points, targets = pair.matches(step=8)
    design = np.hstack([points, np.ones((len(points), 1))])
    affine = np.linalg.lstsq(design, targets, rcond=None)[0].T  # 2x3
    return abs(
        float(np.degrees(np.arctan2(affine[1, 0] - affine[0, 1], affine[0, 0] + affine[1, 1])))
    )


def summary(errors: np.ndarray, counts: np.ndarray) -> dict:
    """SR@5 and SR@10 (% of pairs whose fit error is under 5 / 10 px), the median error and
    the mean match count."""
    return {
        "sr5": round(100 * float(np.mean(errors < 5)), 1),
        "sr10": round(100 * float(np.mean(errors < 10)), 1),
        "median_px": round(float(np.median(errors)), 2),
        "matches": round(float(np.mean(counts)), 1),
    }


def score(weights: Path, sets: dict, selection: Selection = Selection()) -> dict[str, dict]:
    """The ``summary`` of ELoFTR-tiny weights ``weights`` on each set."""
    matcher = selection_matcher(weights, selection)
    return {name: summary(*pair_results(matcher, pairs)) for name, pairs in sets.items()}


def selection_score(result: dict[str, dict]) -> float:
    """The figure weights are chosen by: the mean SR@10 over the sets."""
    return round(float(np.mean([entry["sr10"] for entry in result.values()])), 2)
