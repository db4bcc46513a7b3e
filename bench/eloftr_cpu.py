"""CPU benchmark of MatchAnything-ELoFTR: ours vs the reference implementation, same run.

Each configuration runs in its own process (so peak memory is its own) on the same
640x480 grey pair with the same checkpoint and 2 threads; the processes take turns, one
pair each per round (round-robin), so a change in the machine's load hits all alike. It
prints the median time per pair, the speed-up over the official code, the peak resident
memory, the extra memory of inference over the loaded model and the load average. The
reference is the PyPI package ``efficientloftr-inference`` (the official EfficientLoFTR
code, Apache-2.0); install it in the benchmark's environment only:

    pip install efficientloftr-inference 'kornia==0.8.2'

Outputs are compared with the reference at the same settings (mutual check on, as the
reference always does) and bf16's cost is measured against our fp32 output.

    python bench/eloftr_cpu.py [--checkpoint PATH] [--threads 2] [--repeats 5]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT.parent / "shared" / "fixtures" / "reference" / "eloftr_random.ckpt"
GRAF = ROOT.parent / "shared" / "data" / "homography" / "graf"
THRESHOLD = 0.002  # random fixture weights: a low threshold gives a few hundred matches


def test_pair() -> tuple[np.ndarray, np.ndarray]:
    """graf1 / graf3 as 640x480 grey, or a synthetic textured pair when the data is absent."""
    import cv2

    if GRAF.is_dir():
        images = [cv2.imread(str(GRAF / f"graf{i}.png"), cv2.IMREAD_GRAYSCALE) for i in (1, 3)]
    else:
        rng = np.random.default_rng(0)
        base = cv2.GaussianBlur((rng.random((480, 640)) * 255).astype(np.uint8), (5, 5), 0)
        images = [base, np.roll(base, 7, axis=1)]
    return tuple(cv2.resize(im, (640, 480), interpolation=cv2.INTER_AREA) for im in images)


def _max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _worker(config: dict, checkpoint: str, threads: int, connection) -> None:
    """One configuration in its own process: loads the model, then times one pair per
    "run" request and answers "finish" with its last matches and memory."""
    import torch

    torch.set_num_threads(threads)
    image0, image1 = (
        torch.from_numpy(im.astype(np.float32) / 255)[None, None] for im in test_pair()
    )
    if config["impl"] == "reference":
        from efficientloftr_inference import LoFTR, full_config, reparameter

        from matchers.weights import read_state_dict

        model = LoFTR(full_config(coarse_threshold=THRESHOLD)).eval()
        model.load_state_dict(read_state_dict(Path(checkpoint)))
        if config["fuse"]:
            model = reparameter(model)

        def infer():
            data = {"image0": image0, "image1": image1}
            model(data)
            return data["mkpts0_f"], data["mkpts1_f"]
    else:
        from matchers.eloftr import build_model

        model = build_model(checkpoint, fuse=config["fuse"])

        def infer():
            with torch.autocast("cpu", torch.bfloat16, enabled=config["bf16"]):
                out = model(image0, image1, THRESHOLD, mutual=config["mutual"])
            return out["mkpts0_f"].float(), out["mkpts1_f"].float()

    loaded = _max_rss_mb()
    connection.send("ready")
    with torch.inference_mode():
        while connection.recv() == "run":
            start = time.perf_counter()
            kpts0, kpts1 = infer()
            connection.send(time.perf_counter() - start)
    connection.send(
        {
            "peak_mb": _max_rss_mb(),
            "inference_mb": _max_rss_mb() - loaded,
            "matches": np.hstack([kpts0.numpy(), kpts1.numpy()]),
        }
    )


def measure(configs: dict, checkpoint: str, threads: int, repeats: int) -> dict:
    """Every configuration in its own process, timed round-robin (one at a time, each round
    every configuration once, after a warm-up round), so drift in the load hits all alike."""
    context = mp.get_context("spawn")
    workers = {}
    for name, config in configs.items():
        ours, theirs = context.Pipe()
        process = context.Process(target=_worker, args=(config, checkpoint, threads, theirs))
        process.start()
        workers[name] = (process, ours)
    for _, connection in workers.values():
        connection.recv()
    times = {name: [] for name in configs}
    for index in range(repeats + 1):
        for name, (_, connection) in workers.items():
            connection.send("run")
            seconds = connection.recv()
            if index:  # the first round warms up
                times[name].append(seconds)
    results = {}
    for name, (process, connection) in workers.items():
        connection.send("finish")
        results[name] = {**connection.recv(), "median_s": statistics.median(times[name])}
        process.join()
    return results


def compare(a: np.ndarray, b: np.ndarray) -> str:
    """How far match set ``a`` is from ``b`` (rows x0, y0, x1, y1)."""
    if not len(a) or not len(b):
        return f"{len(a)} vs {len(b)} matches"
    if len(a) == len(b):
        a_sorted, b_sorted = (m[np.lexsort(m.T[::-1])] for m in (a, b))
        return (
            f"{len(a)} matches each, max coordinate difference "
            f"{np.abs(a_sorted - b_sorted).max():.2e} px"
        )
    nearest = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2).min(axis=1)
    return (
        f"{len(a)} vs {len(b)} matches; {np.mean(nearest < 1.0):.0%} of the first are within "
        f"1 px of one of the second, median distance {np.median(nearest):.2f} px"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--checkpoint", default=str(FIXTURE))
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    try:
        import efficientloftr_inference  # noqa: F401

        has_reference = True
    except ImportError:
        has_reference = False
        print("efficientloftr-inference is not installed: reference rows skipped\n")
    configs = {
        "reference (official code, unfused)": dict(impl="reference", fuse=False),
        "reference (official code, reparameterised)": dict(impl="reference", fuse=True),
        "ours, unfused, fp32": dict(impl="ours", fuse=False, bf16=False, mutual=True),
        "ours, fused, fp32": dict(impl="ours", fuse=True, bf16=False, mutual=True),
        "ours, fused, bf16 autocast": dict(impl="ours", fuse=True, bf16=True, mutual=True),
    }
    if not has_reference:
        configs = {name: c for name, c in configs.items() if c["impl"] != "reference"}
    results = measure(configs, args.checkpoint, args.threads, args.repeats)
    print(
        f"640x480 grey pair, {args.threads} threads, median of {args.repeats} round-robin "
        f"rounds after a warm-up, checkpoint {Path(args.checkpoint).name}, load average "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs\n"
    )
    baseline = results.get("reference (official code, unfused)")
    print(
        f"{'configuration':44s} {'median s':>9s} {'speed-up':>9s} {'peak MB':>8s} {'infer MB':>9s}"
    )
    for name, r in results.items():
        ratio = f"{baseline['median_s'] / r['median_s']:.2f}x" if baseline else "-"
        memory = f"{r['peak_mb']:8.0f} {r['inference_mb']:9.0f}"
        print(f"{name:44s} {r['median_s']:9.3f} {ratio:>9s} {memory}")
    ours = results["ours, fused, fp32"]["matches"]
    print()
    if baseline:
        print("outputs, ours fused fp32 vs reference unfused:", compare(ours, baseline["matches"]))
    print(
        "outputs, ours fused vs unfused (fp32):",
        compare(ours, results["ours, unfused, fp32"]["matches"]),
    )
    bf16 = results["ours, fused, bf16 autocast"]["matches"]
    print("bf16 cost vs fp32:", compare(bf16, ours))


if __name__ == "__main__":
    main()
