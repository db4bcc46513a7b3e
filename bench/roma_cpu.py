"""CPU benchmark of MatchAnything-ROMA: time and peak memory per pair at MatchAnything's
resolution, ours against the official code's figures.

Each configuration runs in its own process (so peak memory is its own): the full-size
network with random weights (the cost does not depend on the values, and no official
weights are needed), graf1 / graf3 at 640x480 RGB (the demo's forced size) stretched to
560x560 and 864x864, the symmetric two-pass inference and the threshold-balanced sampling of
5000 matches. It prints the median seconds per pair after a warm-up, the peak resident
memory, the memory with the model built, and the sampling's share.

The official figures were measured on the same kind of machine (x86_64 VM, 2 cores,
2 threads, fp32, random weights, the same pair; ``../shared/fixtures/reference/README.md``):
104.0 s median per pair (6.5-7.0 s of it sampling) and 6.86 GB peak RSS. The official code
is not vendored here, so it is not re-run.

    python bench/roma_cpu.py [--threads 2] [--repeats 2] [--configs fp32,bf16]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import time
from pathlib import Path
from queue import Empty

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GRAF = ROOT.parent / "shared" / "data" / "homography" / "graf"
REFERENCE = {"median_s": 104.0, "sampling_s": 6.75, "peak_mb": 6860.0}


def test_pair(width: int = 640, height: int = 480) -> list[np.ndarray]:
    """graf1 / graf3 as RGB at width x height, or a synthetic textured pair when the data
    is absent."""
    import cv2

    if GRAF.is_dir():
        images = [cv2.imread(str(GRAF / f"graf{i}.png"))[..., ::-1] for i in (1, 3)]
    else:
        rng = np.random.default_rng(0)
        base = cv2.GaussianBlur((rng.random((480, 640, 3)) * 255).astype(np.uint8), (5, 5), 0)
        images = [base, np.roll(base, 7, axis=1)]
    return [cv2.resize(im, (width, height), interpolation=cv2.INTER_AREA) for im in images]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_s() -> float:
    """CPU seconds of this process, all threads (stable when the machine is shared)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _run(config: dict, threads: int, repeats: int, queue) -> None:
    import torch

    from matchers.roma.network import RomaNetwork
    from matchers.roma.sampling import threshold_balanced

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    network = RomaNetwork().eval().fuse()
    built = _rss_mb()
    image0, image1 = (
        torch.from_numpy(im.astype(np.float32) / 255).permute(2, 0, 1) for im in test_pair()
    )
    totals, samplings, cpu = [], [], []
    with torch.inference_mode():
        for index in range(repeats + 1):
            start, start_cpu = time.perf_counter(), _cpu_s()
            with torch.autocast("cpu", torch.bfloat16, enabled=config["bf16"]):
                out = network(image0, image1)
            sampled = time.perf_counter()
            generator = torch.Generator().manual_seed(0)
            matches = threshold_balanced(
                out["warp"].float(), out["certainty"].float(), 5000, generator=generator
            )
            if index:  # the first run warms up
                totals.append(time.perf_counter() - start)
                samplings.append(time.perf_counter() - sampled)
                cpu.append(_cpu_s() - start_cpu)
    queue.put(
        {
            "median_s": statistics.median(totals),
            "runs_s": totals,
            "cpu_s": statistics.median(cpu),
            "sampling_s": statistics.median(samplings),
            "peak_mb": _rss_mb(),
            "built_mb": built,
            "matches": len(matches),
        }
    )


def measure(config: dict, threads: int, repeats: int) -> dict:
    context = mp.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=_run, args=(config, threads, repeats, queue))
    process.start()
    while True:
        try:
            result = queue.get(timeout=5)
            break
        except Empty:
            if not process.is_alive():
                raise RuntimeError(f"{config} failed (exit code {process.exitcode})") from None
    process.join()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--configs", default="fp32,bf16", help="comma-separated: fp32, bf16")
    args = parser.parse_args()
    configs = {"fp32": {"bf16": False}, "bf16": {"bf16": True}}
    results = {
        name: measure(configs[name], args.threads, args.repeats) for name in args.configs.split(",")
    }
    print(
        f"MatchAnything-ROMA, 640x480 RGB pair -> 560 + 864 symmetric passes + sampling of "
        f"5000, {args.threads} threads, median of {args.repeats} after a warm-up\n"
    )
    header = f"{'configuration':34s} {'s/pair':>8s} {'speed-up':>9s} {'sampling s':>11s}"
    print(f"{header} {'peak MB':>8s} {'peak':>6s} {'built MB':>9s}")
    reference = REFERENCE
    print(
        f"{'official code (fixture README)':34s} {reference['median_s']:8.1f} {'1.00x':>9s} "
        f"{reference['sampling_s']:11.2f} {reference['peak_mb']:8.0f} {'100%':>6s} {'-':>9s}"
    )
    for name, r in results.items():
        print(
            f"{'ours, ' + name:34s} {r['median_s']:8.1f} "
            f"{reference['median_s'] / r['median_s']:8.2f}x {r['sampling_s']:11.2f} "
            f"{r['peak_mb']:8.0f} {r['peak_mb'] / reference['peak_mb']:6.0%} "
            f"{r['built_mb']:9.0f}"
        )
    for name, r in results.items():
        runs = ", ".join(f"{t:.1f}" for t in r["runs_s"])
        print(
            f"ours, {name}: runs {runs} s; {r['cpu_s']:.1f} CPU s per pair over all threads "
            f"(= {r['cpu_s'] / args.threads:.1f} s on {args.threads} idle cores); "
            f"{r['matches']} matches sampled"
        )


if __name__ == "__main__":
    main()
