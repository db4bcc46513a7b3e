"""Choose between trained ELoFTR weights without the evaluation sets: registration success on
pairs that no training step drew (``pretrain/selection.py`` defines the three sets: the
paired source's held-apart scenes, synthetic pairs with a stimulus on every one, bi-temporal
pairs). Printed per set and model: SR@5/10 of a RANSAC homography's error against the
ground-truth flow, the median error and the mean match count, then the selection score (mean
SR@10 over the sets).

    python bench/model_selection.py WEIGHTS_OR_RUN [...] [--pairs 40] [--size 384]

A run folder (``runs/NAME``) is read from its ``checkpoint.pt`` and ``config.json``, so a run
can be compared while it trains.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path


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
    from pretrain.selection import Selection, draw_sets, score, selection_score

    defaults = Selection()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("weights", type=Path, nargs="+", help="safetensors files or run folders")
    parser.add_argument("--pairs", type=int, default=defaults.pairs, help="pairs per set")
    parser.add_argument("--size", type=int, default=defaults.size, help="pair side (x32)")
    parser.add_argument("--threshold", type=float, default=defaults.threshold)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    selection = Selection(args.size, args.pairs, defaults.seed, args.threshold)
    sets = draw_sets(selection)
    print(f"{args.pairs} pairs per set at {args.size} px, threshold {args.threshold}")
    header = ("set", "model", "SR@5", "SR@10", "median px", "matches")
    print("{:20s} {:42s} {:>5s} {:>6s} {:>10s} {:>8s}".format(*header))
    with tempfile.TemporaryDirectory() as scratch:
        for path in (weights_file(w, Path(scratch)) for w in args.weights):
            result = score(path, sets, selection)
            for name, entry in result.items():
                print(
                    f"{name:20s} {path.stem[:42]:42s} {entry['sr5']:5.0f} {entry['sr10']:6.0f} "
                    f"{entry['median_px']:10.1f} {entry['matches']:8.0f}"
                )
            print(f"{'selection score':20s} {path.stem[:42]:42s} {selection_score(result):12.1f}")


if __name__ == "__main__":
    main()
