"""Choose between trained ELoFTR weights without the evaluation sets: registration success on
pairs that no training step drew.

Three sets, each drawn with a fixed seed from the training data engine at ``--size`` (larger
than the training crops, as the app runs larger):
- *paired, held apart*: the paired source's validation scenes (visible <-> thermal, both
  directions) under the homography source's random warps; real modality change, no stimulus;
- *synthetic*: single training images under random warps with a cross-modal stimulus on every
  pair (the 8 generators of the long runs), a seed no run uses;
- *bi-temporal*: the pixel-aligned change-detection pairs (levir_cd, dsifn_cd: the same place
  years apart) under the same warps.

Per pair: the matches at ``--threshold``, a RANSAC homography (3 px) and its error, the mean
distance between the fit and the ground-truth flow over the pixels that have one. Printed per
set and model: SR@5/10 (error under 5 / 10 px), the median error and the mean match count.

    python bench/model_selection.py WEIGHTS_OR_RUN [...] [--pairs 40] [--size 384]

A run folder (``runs/NAME``) is read from its ``checkpoint.pt`` and ``config.json``, so a run
can be compared while it trains.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAIRED_CONFIG = ROOT / "configs" / "train" / "tiny-paired-orientation.json"
LONG_CONFIG = ROOT / "configs" / "train" / "tiny-orientation-long.json"
BITEMPORAL = [
    {"path": f"images/{name}", "modalities": ["A", "B"]} for name in ("levir_cd", "dsifn_cd")
]


def weights_file(path: Path, scratch: Path) -> Path:
    """``path`` itself (a safetensors file), or a run folder's checkpoint exported to one."""
    if path.is_file():
        return path
    import torch

    from matchers.eloftr.network import ELoFTR
    from pretrain.train import export_weights

    conf = json.loads((path / "config.json").read_text())["model"]
    state = torch.load(path / "checkpoint.pt", map_location="cpu", weights_only=True)
    model = ELoFTR(conf)
    model.load_state_dict(state["model"])
    out = scratch / f"{path.name}_step{state['step']}.safetensors"
    export_weights(model, out)
    return out


def draw_sets(size: int, count: int, seed: int) -> dict:
    """{set name: [TrainPair]}, the same pairs for every model."""
    from pretrain.config import load_config
    from pretrain.data import PairFactory

    def draw(config: Path, overrides: dict, offset: int) -> list:
        conf = load_config(
            config,
            {
                "data": {"crop": size, **overrides.get("data", {})},
                **{k: v for k, v in overrides.items() if k != "data"},
            },
        )
        factory = PairFactory(conf.data, conf.stimulus)
        rng = np.random.default_rng([seed, offset])
        return [factory(rng)[0] for _ in range(count)]

    paired = {"weights": {"paired": 1.0}, "paired_split": "validation"}
    bitemporal = {"weights": {"paired": 1.0}, "paired": BITEMPORAL}
    return {
        "paired, held apart": draw(PAIRED_CONFIG, {"data": paired}, 1),
        "synthetic": draw(
            LONG_CONFIG,
            {"data": {"weights": {"homography": 1.0}}, "stimulus": {"probability": 1.0}},
            2,
        ),
        "bi-temporal": draw(PAIRED_CONFIG, {"data": bitemporal}, 3),
    }


def fit_error(pair, matches) -> float:
    """Mean distance (px) between the RANSAC homography of ``matches`` and the ground truth
    over the pixels that have one; inf when no fit."""
    import cv2

    if len(matches) < 4:
        return float("inf")
    H, _ = cv2.findHomography(matches.kpts0, matches.kpts1, cv2.RANSAC, 3.0)
    if H is None:
        return float("inf")
    points, targets = pair.matches(step=8)
    mapped = cv2.perspectiveTransform(points[None].astype(np.float64), H)[0]
    return float(np.mean(np.linalg.norm(mapped - targets, axis=1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("weights", type=Path, nargs="+", help="safetensors files or run folders")
    parser.add_argument("--pairs", type=int, default=40, help="pairs per set")
    parser.add_argument("--size", type=int, default=384, help="pair side (multiple of 32)")
    parser.add_argument("--threshold", type=float, default=0.1, help="coarse threshold")
    parser.add_argument("--seed", type=int, default=24681357)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    import torch

    from matchers.registry import create_matcher

    torch.set_num_threads(args.threads)
    sets = draw_sets(args.size, args.pairs, args.seed)
    print(f"{args.pairs} pairs per set at {args.size} px, threshold {args.threshold}")
    header = ("set", "model", "SR@5", "SR@10", "median px", "matches")
    print("{:20s} {:42s} {:>5s} {:>6s} {:>10s} {:>8s}".format(*header))
    with tempfile.TemporaryDirectory() as scratch:
        files = [(w, weights_file(w, Path(scratch))) for w in args.weights]
        for name, pairs in sets.items():
            for _, path in files:
                matcher = create_matcher(
                    "eloftr-tiny",
                    weights=str(path),
                    resize_max=args.size,
                    match_threshold=args.threshold,
                    model={"npe": (224, 224, args.size, args.size)},
                )
                found = [matcher.match(p.image0, p.image1) for p in pairs]
                errors = np.array([fit_error(p, m) for p, m in zip(pairs, found, strict=True)])
                print(
                    f"{name:20s} {Path(path).stem[:42]:42s} {100 * np.mean(errors < 5):5.0f} "
                    f"{100 * np.mean(errors < 10):6.0f} {np.median(errors):10.1f} "
                    f"{np.mean([len(m) for m in found]):8.0f}"
                )


if __name__ == "__main__":
    main()
