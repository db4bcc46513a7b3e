"""Fits the thermal stimulus to real pixel-aligned visible/thermal pairs: the parameter
ranges of ``stimulus.thermal_ranged`` whose synthetic (visible, stimulus(visible)) pairs
have the mean and sd of every ``stimulus_stats`` statistic closest to the real (visible,
thermal) pairs' (``stimulus_stats.distance``), by random search then local refinement.

Only the paired entry's training scenes are fitted; its validation scenes are the check.
Every candidate sees the same crops with the same random draws, so candidates differ by
their ranges alone. Writes the ranges with their provenance and prints the table:

    python -m pretrain.stimulus_fit [--config configs/train/tiny-paired-orientation.json]
        [--out assets/stimulus/thermal_fitted.json] [--evaluations 300] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from matchers.imageio import load_image

from .config import load_config
from .data import image_files
from .paired import aligned_files, scene_of, split_pairs
from .stimulus import THERMAL_BOUNDS, THERMAL_FITTED, night, thermal, thermal_ranged
from .stimulus_stats import STATISTICS, aligned_crops, distance, pair_statistics, summarise

CONFIG = Path("configs/train/tiny-paired-orientation.json")  # relative to the repository root
RANDOM_SHARE = 0.4  # of the evaluations drawn at random; the rest refine the best so far
WIDTH_PREFERENCE = 0.25  # objective bonus for ranges spanning all of their bounds


def real_crops(folder: Path, modalities: Sequence[str], held: Sequence[str], split: str):
    """(visible, other) training-scale crops of the aligned pairs in ``split``, and the pairs'
    file names."""
    pairs = split_pairs(aligned_files(folder, modalities)[0], held, split)
    crops = []
    for first, second in pairs:
        crops += aligned_crops(load_image(first).rgb, load_image(second).rgb)
    return crops, [a.name for a, _ in pairs]


def stimulus_statistics(generator: Callable, visible: Sequence[np.ndarray], seed: int) -> list:
    """pair_statistics of (image, generator(image)) for every image, the k-th drawing from
    a generator seeded by (seed, k)."""
    return [
        pair_statistics(image, generator(image, None, np.random.default_rng([seed, k])))
        for k, image in enumerate(visible)
    ]


def _ranged(ranges: dict) -> Callable:
    return lambda image, depth, rng: thermal_ranged(image, rng, ranges)


def _clip_sorted(values: np.ndarray) -> dict:
    return {
        name: tuple(float(v) for v in sorted(np.clip(pair, *THERMAL_BOUNDS[name])))
        for name, pair in zip(THERMAL_BOUNDS, values, strict=True)
    }


def search(target: dict, visible: Sequence[np.ndarray], evaluations: int, seed: int) -> dict:
    """The ranges closest to ``target`` (a summarise() result) found in ``evaluations``
    candidates: a share at random within THERMAL_BOUNDS, then Gaussian steps around the best
    so far, shrinking from 15% to 2% of each bound's width. The objective is the distance
    plus WIDTH_PREFERENCE times the mean unused share of the bounds, so that of ranges that
    fit alike the widest (the most varied stimulus) wins."""
    rng = np.random.default_rng(seed)
    low, high = np.array(list(THERMAL_BOUNDS.values())).T
    span = high - low
    best, best_objective, start = None, np.inf, time.perf_counter()
    explore = max(1, round(evaluations * RANDOM_SHARE))
    for k in range(evaluations):
        if k < explore:
            values = rng.uniform(low[:, None], high[:, None], (len(low), 2))
        else:
            step = 0.15 * (0.02 / 0.15) ** ((k - explore) / max(1, evaluations - explore - 1))
            values = best + rng.normal(0.0, step, best.shape) * span[:, None]
        ranges = _clip_sorted(values)
        found = distance(target, summarise(stimulus_statistics(_ranged(ranges), visible, seed)))
        candidate = np.array(list(ranges.values()))
        unused = 1 - np.mean((candidate[:, 1] - candidate[:, 0]) / span)
        if found + WIDTH_PREFERENCE * unused < best_objective:
            best, best_distance = candidate, found
            best_objective = found + WIDTH_PREFERENCE * unused
    return {
        "ranges": _clip_sorted(best),
        "distance": round(best_distance, 3),
        "objective": round(best_objective, 3),
        "evaluations": evaluations,
        "random": explore,
        "seconds": round(time.perf_counter() - start, 1),
        "seed": seed,
    }


def _row(name: str, summary: dict, gap: float | None) -> str:
    cells = [f"{summary[s][0]:+.3f} ± {summary[s][1]:.3f}" for s in STATISTICS]
    return f"| {name} | " + " | ".join(cells) + f" | {'' if gap is None else f'{gap:.2f}'} |"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=CONFIG, help="names the paired entry")
    parser.add_argument("--out", type=Path, default=THERMAL_FITTED)
    parser.add_argument("--evaluations", type=int, default=300)
    parser.add_argument("--images", type=int, default=100, help="training images to report on")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    data = load_config(args.config).data
    (entry,) = data.paired
    folder, held = Path(data.root) / entry["path"], entry["validation"]
    crops = {s: real_crops(folder, entry["modalities"], held, s) for s in ("train", "validation")}
    visible = {s: [v for v, _ in c] for s, (c, _) in crops.items()}
    real = {s: summarise(pair_statistics(v, o) for v, o in c) for s, (c, _) in crops.items()}
    fit = search(real["train"], visible["train"], args.evaluations, args.seed)
    files = image_files(Path(data.root), data.image_folders)
    files = files[:: max(1, len(files) // args.images)][: args.images]
    images = [aligned_crops(im, im)[1][0] for im in (load_image(p).rgb for p in files)]
    generators = {"thermal": thermal, "thermal_fitted": _ranged(fit["ranges"]), "night": night}
    table, gaps = {"real train": real["train"], "real validation": real["validation"]}, {}
    gaps["real validation"] = distance(real["train"], real["validation"], real["train"])
    for name, generator in generators.items():
        for split, inputs in (*visible.items(), ("images", images)):
            row = f"{name} {split}"
            table[row] = summarise(stimulus_statistics(generator, inputs, args.seed + 1))
            if split in real:  # in units of the fit scenes' real sds, on held scenes too
                gaps[row] = distance(real[split], table[row], real["train"])
    record = {
        "stimulus": "thermal_fitted",
        "generator": "pretrain.stimulus:thermal_ranged",
        "ranges": fit["ranges"],
        "provenance": {
            "command": "python -m pretrain.stimulus_fit "
            + " ".join(f"--{k} {v}" for k, v in vars(args).items() if k != "out"),
            "pairs": f"{entry['path']}: {entry['modalities'][0]} -> {entry['modalities'][1]}",
            "fit_scenes": sorted({scene_of(Path(n)) for n in crops["train"][1]}),
            "held_scenes": list(held),
            "crops": "each pair at a shorter side of 288 px, three 224 px crops along it",
            "training_images": f"{len(images)} of {list(data.image_folders)}, a centre crop each",
            "objective": "pretrain.stimulus_stats.distance to the fit scenes' real statistics",
            "search": {k: v for k, v in fit.items() if k != "ranges"},
        },
        "statistics": {
            row: {s: [round(x, 4) for x in v] for s, v in summary.items()}
            for row, summary in table.items()
        },
        "distance": {row: round(gap, 3) for row, gap in gaps.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print(f"| pairs | {' | '.join(STATISTICS)} | distance |")
    print("|---" * (len(STATISTICS) + 2) + "|")
    for row, summary in table.items():
        print(_row(row, summary, gaps.get(row)))
    print(
        "distance: to the real statistics of the same scenes (real validation: to real train),"
        " in units of the fit scenes' real sds"
    )
    print(f"{fit['evaluations']} evaluations in {fit['seconds']} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
