"""How well "inliers vs chance" tells right planar fits from wrong ones, on fresh pairs.

Draws homography pairs from the training data engine (a seed the training never uses, the
config's stimulus), matches them, fits a homography (RANSAC, 3 px, the default settings) and
calls the fit right when it maps image 0's pixels within --tolerance px of the ground truth
on average. For each factor it prints how many right and wrong fits a warning at
"inliers < factor x chance inliers" (``EstimatorOptions.chance_inliers``) would flag. This
is how ``matchers.reliability.RELIABLE_FACTOR`` was chosen; no evaluation set is involved.

    python bench/reliability_calibration.py [--matchers eloftr-tiny sift] [--pairs 60]
                                            [--size 448] [--stimulus 0.5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FACTORS = (1.5, 2.0, 2.5, 3.0, 4.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--matchers", nargs="+", default=["eloftr-tiny", "sift"])
    parser.add_argument(
        "--config", type=Path, default=ROOT / "configs" / "train" / "tiny-orientation-finetune.json"
    )
    parser.add_argument("--pairs", type=int, default=60)
    parser.add_argument("--size", type=int, default=448)
    parser.add_argument("--stimulus", type=float, default=0.5, help="stimulus probability")
    parser.add_argument("--tolerance", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=24680)
    args = parser.parse_args()

    import torch

    from matchers.geometry import EstimatorOptions, warp_points
    from matchers.registry import create_matcher
    from pretrain.config import load_config
    from pretrain.data import PairFactory

    torch.set_num_threads(1)
    overrides = {
        "data": {"crop": args.size, "weights": {"homography": 1.0}},
        "stimulus": {"probability": args.stimulus},
    }
    config = load_config(args.config, overrides)
    factory = PairFactory(config.data, config.stimulus)
    rng = np.random.default_rng(args.seed)
    pairs = [factory(rng)[0] for _ in range(args.pairs)]
    options = EstimatorOptions(model="homography")
    for name in args.matchers:
        matcher = create_matcher(name)
        right, wrong = [], []  # (inliers, chance inliers) per fit
        for pair in pairs:
            matches = matcher.match(pair.image0, pair.image1)
            geometry = options.fit(matches.kpts0, matches.kpts1)
            if not geometry.success:
                continue
            chance = options.chance_inliers(matches.kpts0, matches.kpts1)
            ys, xs = np.mgrid[0 : args.size : 8, 0 : args.size : 8]
            truth = pair.flow0[ys.ravel(), xs.ravel()]
            known = np.isfinite(truth).all(1)
            points = np.stack([xs.ravel(), ys.ravel()], 1)[known].astype(float)
            error = np.linalg.norm(warp_points(points, geometry.matrix) - truth[known], axis=1)
            (right if np.mean(error) < args.tolerance else wrong).append(
                (geometry.num_inliers, chance)
            )
        print(f"{name}: {len(right)} right and {len(wrong)} wrong fits of {len(pairs)} pairs")
        for factor in FACTORS:
            flagged_right = sum(inliers < factor * chance for inliers, chance in right)
            flagged_wrong = sum(inliers < factor * chance for inliers, chance in wrong)
            print(
                f"  warn below {factor:g} x chance: {flagged_wrong}/{len(wrong)} wrong fits "
                f"flagged, {flagged_right}/{len(right)} right fits flagged"
            )


if __name__ == "__main__":
    main()
