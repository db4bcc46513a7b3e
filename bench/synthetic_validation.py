"""Match precision of a trained ELoFTR on fresh pairs from the training data engine.

Draws pairs with a seed the training never uses (homography and depth sources, with and
without stimulus), matches them at the training crop size and prints, per coarse
threshold and mutual setting, the mean number of matches and the fraction within 3 px
of the ground-truth flow (among matches whose image-0 pixel has ground truth). This is
how the shipped model's default threshold and resolution were chosen (no evaluation set is
involved). ``--size`` draws larger pairs than the training crops and ``--resize`` runs the
matcher at other resolutions, to see how the model transfers to the sizes it is run at.

    python bench/synthetic_validation.py WEIGHTS.safetensors [--config configs/train/tiny.json]
                                         [--pairs 24] [--stimulus 1.0]
                                         [--size 512 --resize 256 384 512 --tolerance 6]
                                         [--bf16]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("weights", type=Path)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "train" / "tiny.json")
    parser.add_argument("--pairs", type=int, default=24)
    parser.add_argument("--seed", type=int, default=987654)
    parser.add_argument(
        "--stimulus", type=float, help="stimulus probability (default: the config's)"
    )
    parser.add_argument("--size", type=int, help="pair side (default: the config's crop)")
    parser.add_argument(
        "--resize", type=int, nargs="+", help="matcher resize_max values (default: --size)"
    )
    parser.add_argument("--tolerance", type=float, default=3.0, help="px at the pair's size")
    parser.add_argument("--bf16", action="store_true", help="run under bf16 autocast")
    args = parser.parse_args()

    import torch

    from matchers.registry import create_matcher
    from pretrain.config import load_config
    from pretrain.data import PairFactory

    torch.set_num_threads(1)
    overrides: dict = {"data": {"weights": {"homography": 0.7, "depth": 0.3}}}
    if args.size is not None:
        overrides["data"]["crop"] = args.size
    if args.stimulus is not None:
        overrides["stimulus"] = {"probability": args.stimulus}
    config = load_config(args.config, overrides)
    factory = PairFactory(config.data, config.stimulus)
    rng = np.random.default_rng(args.seed)
    pairs = [factory(rng) for _ in range(args.pairs)]
    trained = load_config(args.config).data.crop
    settings = [(r, m) for r in args.resize or [config.data.crop] for m in (False, True)]
    for resize, mutual in settings:
        matcher = create_matcher(
            "eloftr-tiny",
            weights=str(args.weights),
            resize_max=resize,
            match_threshold=0.01,  # the lowest threshold listed below
            mutual=mutual,
            bf16=args.bf16,
            model={"npe": (trained, trained, resize, resize)},
        )
        found = [matcher.match(p.image0, p.image1) for p, _ in pairs]
        for threshold in (0.01, 0.02, 0.05, 0.1, 0.2, 0.3):
            counts, precisions = [], []
            for (pair, _), matches in zip(pairs, found, strict=True):
                kept = matches.above(threshold)
                counts.append(len(kept))
                if len(kept):
                    pixel = np.round(kept.kpts0).astype(int)
                    truth = pair.flow0[pixel[:, 1], pixel[:, 0]]
                    known = np.isfinite(truth).all(1)  # matches where the GT is defined
                    if known.any():
                        error = np.linalg.norm(truth[known] - kept.kpts1[known], axis=1)
                        precisions.append(np.mean(error < args.tolerance))
            precision = np.mean(precisions) if precisions else 0.0
            print(
                f"resize {resize} mutual {mutual!s:5s} threshold {threshold:.2f}: "
                f"{np.mean(counts):7.1f} matches/pair, "
                f"precision@{args.tolerance:g}px {precision:.3f}"
            )


if __name__ == "__main__":
    main()
