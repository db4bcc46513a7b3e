"""CPU benchmark of the shipped ELoFTR-tiny: seconds per 640x480 pair, end to end.

Times ``create_matcher("eloftr-tiny").match`` (grey conversion, resize to 640, padding,
network, mapping back) on graf1 / graf3 resized to 640x480 (a synthetic textured pair
when the data is absent), median over round-robin repeats after one warm-up, for each
thread count;
with bf16 autocast too, and SIFT on the same pair for scale, with the load average (the
machines are shared). Prints the figures; never a pass/fail.

    python bench/eloftr_tiny_cpu.py [--threads 1 2] [--repeats 5] [--compare OTHER.safetensors]

``--compare`` times other ELoFTR weights (e.g. an earlier model) in the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GRAF = ROOT.parent / "shared" / "data" / "homography" / "graf"


def test_pair() -> tuple[np.ndarray, np.ndarray]:
    import cv2

    if GRAF.is_dir():
        images = [cv2.imread(str(GRAF / f"graf{i}.png")) for i in (1, 3)]
    else:
        rng = np.random.default_rng(0)
        base = cv2.GaussianBlur((rng.random((480, 640, 3)) * 255).astype(np.uint8), (5, 5), 0)
        images = [base, np.roll(base, 7, axis=1)]
    return tuple(cv2.resize(im, (640, 480), interpolation=cv2.INTER_AREA) for im in images)


def seconds_per_pair(matchers: dict, pair, repeats: int) -> dict[str, tuple[float, int]]:
    """Median seconds and match count per matcher, timed round-robin (each round times every
    matcher once) after one warm-up each, so drift in the machine's load hits all alike."""
    counts = {label: len(matcher.match(*pair)) for label, matcher in matchers.items()}
    times: dict[str, list[float]] = {label: [] for label in matchers}
    for _ in range(repeats):
        for label, matcher in matchers.items():
            start = time.perf_counter()
            matcher.match(*pair)
            times[label].append(time.perf_counter() - start)
    return {label: (statistics.median(times[label]), counts[label]) for label in matchers}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--compare", type=Path, help="other ELoFTR weights timed alongside")
    args = parser.parse_args()

    import torch

    from matchers.registry import create_matcher

    pair = test_pair()
    print(
        f"640x480 pair ({'graf1/graf3' if GRAF.is_dir() else 'synthetic'}), median of "
        f"{args.repeats}"
    )
    timed = [
        ("eloftr-tiny", "eloftr-tiny", {}),
        ("  + bf16", "eloftr-tiny", {"bf16": True}),
        ("sift", "sift", {}),
    ]
    if args.compare:
        timed.append(("compared", "eloftr-tiny", {"weights": str(args.compare)}))
    matchers = {label: create_matcher(name, **options) for label, name, options in timed}
    for threads in args.threads:
        torch.set_num_threads(threads)
        for label, (median, count) in seconds_per_pair(matchers, pair, args.repeats).items():
            print(f"  {label:12s} {threads} thread(s): {median:.3f} s/pair, {count} matches")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
