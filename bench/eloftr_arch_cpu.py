"""CPU cost of ELoFTR-tiny architecture variants before training one: seconds per 640x480
pair by stage, with random weights, against the shipped architecture in the same run.

A trained model's time depends on how many coarse matches it refines, and random weights
match nothing, so the fine stage here refines a fixed number of random cell pairs
(``--matches``, 1834 by default: the shipped model's count on graf 1/3 at 640x480) on the
full-resolution FPN maps, the path the network takes when matches are dense. Each variant is
a JSON object of overrides on the shipped model's architecture; the stages are timed
round-robin (every variant once per round) after a warm-up, so drift in the machine's load
hits all alike. Prints medians and each total's ratio to the first variant's.

    python bench/eloftr_arch_cpu.py [--variant NAME=JSON ...] [--matches 1834] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "assets" / "eloftr_tiny" / "train_config.json"
DEFAULT_VARIANTS = {
    "shipped": {},
    "widths 16/32/64": {"block_dims": [16, 32, 64], "d_model": 64},
    "widths 20/40/80": {"block_dims": [20, 40, 80], "d_model": 80},
    "3 blocks at 1/8": {"stage_blocks": [1, 2, 3, 3]},
    "one self+cross": {"layers": ["self", "cross"]},
    "self-similarity input": {"input": "self_similarity"},
}
STAGES = ("encode", "coarse", "fpn", "fine")


def stage_timers(model_conf: dict, matches: int):
    """name -> zero-argument callable per stage, for a random-weight network of ``model_conf``
    on a random 640x480 pair."""
    import torch

    from matchers.eloftr.matching import cell_origins, coarse_matching, fine_matching, fine_windows
    from matchers.eloftr.network import FINE_CHUNK, ELoFTR

    net = ELoFTR(model_conf).eval().fuse()
    generator = torch.Generator().manual_seed(0)
    image0, image1 = torch.rand(2, 1, 1, 480, 640, generator=generator)
    with torch.inference_mode():
        c0, c1, levels = net._encode(image0, image1)
        fine0, fine1 = net._fine_maps(levels)
    width = c0.shape[3]
    cells = torch.randint(0, c0.shape[2] * width, (2, matches), generator=generator)
    coarse = {
        "b_ids": torch.zeros(matches, dtype=torch.long),
        "i_ids": cells[0],
        "j_ids": cells[1],
        "mkpts0_c": cell_origins(cells[0], width, net.conf["fine_window"]),
        "mkpts1_c": cell_origins(cells[1], width, net.conf["fine_window"]),
    }

    def fine():
        for start in range(0, matches, FINE_CHUNK):
            chunk = {key: value[start : start + FINE_CHUNK] for key, value in coarse.items()}
            fine_matching(
                *fine_windows(fine0, fine1, chunk, net.conf["fine_window"]), chunk, net.conf
            )

    return {
        "encode": lambda: net._encode(image0, image1),
        "coarse": lambda: coarse_matching(c0, c1, net.conf, 0.1),
        "fpn": lambda: net._fine_maps(levels),
        "fine": fine,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", action="append", default=[], metavar="NAME=JSON")
    parser.add_argument("--matches", type=int, default=1834)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    shipped = json.loads(SHIPPED.read_text())["model"]
    variants = dict(DEFAULT_VARIANTS)
    for text in args.variant:
        name, _, overrides = text.partition("=")
        variants[name] = json.loads(overrides)
    timers = {
        name: stage_timers({**shipped, **over}, args.matches) for name, over in variants.items()
    }
    times = {name: {stage: [] for stage in STAGES} for name in variants}
    with torch.inference_mode():
        for round_index in range(args.repeats + 1):
            for name, stages in timers.items():
                for stage, run in stages.items():
                    start = time.perf_counter()
                    run()
                    if round_index:  # round 0 is the warm-up
                        times[name][stage].append(time.perf_counter() - start)
    print(
        f"640x480, {args.matches} fine matches, {args.threads} thread(s), median of {args.repeats}"
    )
    print(f"  {'variant':24s} " + " ".join(f"{s:>7s}" for s in STAGES) + "   total  ratio")
    reference = None
    for name in variants:
        medians = [statistics.median(times[name][stage]) for stage in STAGES]
        total = sum(medians)
        reference = reference or total
        cells = " ".join(f"{m:7.3f}" for m in medians)
        print(f"  {name:24s} {cells} {total:7.3f}  {total / reference:5.2f}")


if __name__ == "__main__":
    main()
