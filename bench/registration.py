"""End-to-end time of one pair through the pair pipeline: the matcher alone against the
two-stage registration (global alignment, matching on the pre-aligned pair, verification).

Both images are scaled to cover 640x480 (aspect kept) and centre-cropped to it, so each pair
is exactly the 640x480 the matcher then runs at (a square image fitted inside 640x480
instead would be 480x480 and matched at 640x640, a third more cells); scaling and cropping
keep a similarity between the images a similarity. Timed is ``match_pair`` (image loading excluded):
the best and the median of ``--runs`` runs, with ``--threads`` torch threads. The figure to
read is the two-stage time and how many matchings it ran.

    python bench/registration.py [IMG0 IMG1] [--matcher eloftr-tiny] [--runs 7] [--threads 2]
"""

from __future__ import annotations

import argparse
import io
import time
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "assets" / "examples"
SIZE = (640, 480)


def scaled_and_cropped(path: Path):
    from PIL import Image

    from matchers.imageio import load_image

    buffer = io.BytesIO()
    image = Image.open(path).convert("RGB")
    factor = max(SIZE[0] / image.width, SIZE[1] / image.height)
    image = image.resize((round(image.width * factor), round(image.height * factor)), Image.LANCZOS)
    left, top = (image.width - SIZE[0]) // 2, (image.height - SIZE[1]) // 2
    image = image.crop((left, top, left + SIZE[0], top + SIZE[1]))
    image.save(buffer, format="PNG")
    return load_image(buffer.getvalue(), name=path.name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("images", nargs="*", type=Path)
    parser.add_argument("--matcher", default="eloftr-tiny")
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    import cv2
    import torch

    from matchers.pipeline import match_pair
    from matchers.registry import create_matcher
    from matchers.settings import MatchSettings

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    paths = args.images or [EXAMPLES / "thermal_vis_1.jpg", EXAMPLES / "thermal_vis_2.jpg"]
    image0, image1 = (scaled_and_cropped(p) for p in paths)
    matcher = create_matcher(args.matcher)
    print(
        f"{paths[0].name} {image0.width}x{image0.height} -> {paths[1].name} "
        f"{image1.width}x{image1.height}, {args.matcher}, "
        f"{args.threads} threads, {args.runs} runs"
    )
    print(f"{'pipeline':28s} {'best s':>7s} {'median s':>9s} {'matchings':>9s} {'inliers':>8s}")
    for prealign in ("none", "global"):
        settings = MatchSettings(args.matcher, prealign=prealign)
        match_pair(image0, image1, matcher, settings)  # warm-up
        times = []
        for _ in range(args.runs):
            start = time.perf_counter()
            outcome = match_pair(image0, image1, matcher, settings)
            times.append(time.perf_counter() - start)
        found = outcome.prealignment
        matchings = len(found.candidates) if found else 1
        print(
            f"{prealign:28s} {min(times):7.3f} {np.median(times):9.3f} {matchings:9d} "
            f"{outcome.geometry.num_inliers:8d}"
        )
        if found:
            print(f"  {found.note()}; stage 1 {found.seconds:.3f} s")


if __name__ == "__main__":
    main()
