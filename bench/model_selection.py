"""Choose between trained ELoFTR weights without the evaluation sets: registration success on
pairs that no training step drew (``pretrain/selection.py`` defines the three sets: the
paired source's held-apart scenes, synthetic pairs with a stimulus on every one, bi-temporal
pairs). Printed per set and model: SR@5/10 of a RANSAC homography's error against the
ground-truth flow, the median error and the mean match count, then the selection score (mean
SR@10 over the sets). ``--by-rotation`` adds SR@10 per band of the pairs' ground-truth
rotation, to tell a modality failure from a geometric one.

    python bench/model_selection.py WEIGHTS_OR_RUN [...] [--pairs 40] [--size 384] [--by-rotation]

A run folder (``runs/NAME``) is read from its ``checkpoint.pt`` and ``config.json``, so a run
can be compared while it trains.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

BAND_DEG = 20  # width of the rotation bands of --by-rotation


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


def main() -> None:
    from pretrain.selection import (
        Selection,
        draw_sets,
        pair_results,
        rotation_deg,
        selection_matcher,
        selection_score,
        summary,
    )

    defaults = Selection()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("weights", type=Path, nargs="+", help="safetensors files or run folders")
    parser.add_argument("--pairs", type=int, default=defaults.pairs, help="pairs per set")
    parser.add_argument("--size", type=int, default=defaults.size, help="pair side (x32)")
    parser.add_argument("--threshold", type=float, default=defaults.threshold)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--by-rotation", action="store_true", help="SR@10 per rotation band")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    selection = Selection(args.size, args.pairs, defaults.seed, args.threshold)
    sets = draw_sets(selection)
    print(f"{args.pairs} pairs per set at {args.size} px, threshold {args.threshold}")
    header = ("set", "model", "SR@5", "SR@10", "median px", "matches")
    print("{:20s} {:42s} {:>5s} {:>6s} {:>10s} {:>8s}".format(*header))
    if args.by_rotation:
        rotations = {n: np.array([rotation_deg(p) for p in pairs]) for n, pairs in sets.items()}
    with tempfile.TemporaryDirectory() as scratch:
        for path in (weights_file(w, Path(scratch)) for w in args.weights):
            matcher = selection_matcher(path, selection)
            result = {}
            for name, pairs in sets.items():
                errors, counts = pair_results(matcher, pairs)
                result[name] = entry = summary(errors, counts)
                print(
                    f"{name:20s} {path.stem[:42]:42s} {entry['sr5']:5.0f} {entry['sr10']:6.0f} "
                    f"{entry['median_px']:10.1f} {entry['matches']:8.0f}"
                )
                if args.by_rotation:
                    print_bands(errors, rotations[name])
            print(f"{'selection score':20s} {path.stem[:42]:42s} {selection_score(result):12.1f}")


def band_cells(errors: np.ndarray, rotations: np.ndarray, success_px: float = 10.0) -> str:
    """SR@10 (% of errors under ``success_px``) of the pairs in each rotation band, with
    their number."""
    cells = []
    for low in range(0, 180, BAND_DEG):
        inside = (rotations >= low) & (rotations < low + BAND_DEG)
        if inside.any():
            sr10 = 100 * np.mean(errors[inside] < success_px)
            cells.append(f"{low}-{low + BAND_DEG} deg: {sr10:.0f} ({inside.sum()})")
    return ", ".join(cells)


def print_bands(errors: np.ndarray, rotations: np.ndarray) -> None:
    print(f"{'':20s} SR@10 by rotation  " + band_cells(errors, rotations))


if __name__ == "__main__":
    main()
