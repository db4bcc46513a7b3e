"""GPU check of both re-implemented models: fixture equivalence against the CPU, and speed.

1. Equivalence: ELoFTR with the reference fixture's random checkpoint on the fixture pair
   (320x256, coarse threshold 0.002) and the reduced ROMA of the fixtures (end to end,
   matches drawn with a fixed seed) run on the CPU in float32 and on the device in float32
   and under float16 autocast; prints the match counts and the largest coordinate
   difference from the CPU's matches.
2. Speed at 640x480 (graf1 / graf3, a synthetic pair without the data): ELoFTR full size
   with the fixture checkpoint, ROMA full size with random weights (a random ViT-L/14 for
   DINOv2; the cost does not depend on the values), with and without float16 autocast,
   median milliseconds per pair after a warm-up, next to the paper's figures on an RTX 3090.

Prints markdown tables; never a pass/fail. ``--device cpu --quick`` runs it on a CPU with
small sizes (the reduced ROMA, 320x256, one repeat) to check the script itself.

    python bench/gpu_check.py [--device cuda] [--repeats 10] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from roma_cpu import test_pair  # the same pair as the CPU benchmark

from matchers.devices import resolve_device

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT.parent / "shared" / "fixtures" / "reference"
PAPER_MS = {"ELoFTR": 40, "ROMA": 303}  # MatchAnything, per pair on an RTX 3090
REDUCED_ROMA = {  # roma_reduced_config.json with the fixtures' 2-block ViT-S/14-width DINOv2
    "vit": {"dim": 384, "depth": 2, "heads": 6},
    "medium_dim": 32,
    "coarse_res": 112,
    "upsample_res": 168,
}


def precisions(device: torch.device):
    """(label, device, fp16 autocast) of every run, the CPU's float32 first."""
    runs = [("CPU fp32", torch.device("cpu"), False), (f"{device.type} fp32", device, False)]
    return runs + (
        [(f"{device.type} fp16 autocast", device, True)] if device.type == "cuda" else []
    )


def autocast(device: torch.device, fp16: bool):
    return torch.autocast(device.type, torch.float16, enabled=fp16)


def difference(rows: np.ndarray, reference: np.ndarray) -> str:
    """Largest distance from a match (x0, y0, x1, y1) to the nearest of the reference's."""
    if not len(rows) or not len(reference):
        return "-"
    nearest = np.abs(rows[:, None, :] - reference[None, :, :]).max(axis=2).min(axis=1)
    return f"{nearest.max():.2e}"


def equivalence_eloftr(device: torch.device) -> list[tuple]:
    from matchers.eloftr import build_model

    io = torch.load(REFERENCE / "eloftr_io.pt", weights_only=True)
    model = build_model(REFERENCE / "eloftr_random.ckpt")
    results = []
    for label, where, fp16 in precisions(device):
        model = model.to(where)
        with torch.inference_mode(), autocast(where, fp16):
            out = model(io["image0"].to(where), io["image1"].to(where), 0.002)
        results.append((label, torch.cat([out["mkpts0_f"], out["mkpts1_f"]], 1).float().cpu()))
    return results


def roma_files(folder: Path) -> tuple[str, str]:
    """The reduced ROMA of the fixtures as the two files users hold (as tests/test_roma.py)."""
    checkpoint, backbone = folder / "roma.ckpt", folder / "dinov2.pth"
    weights = {}
    for name in ("roma_vgg19bn.pt", "roma_reduced.pt", "roma_dinov2_small.pt"):
        data = torch.load(REFERENCE / name, weights_only=True)
        weights[name] = {k[8:]: v for k, v in data.items() if k.startswith("weights.")}
    torch.save(
        {"state_dict": {**weights["roma_vgg19bn.pt"], **weights["roma_reduced.pt"]}}, checkpoint
    )
    torch.save(weights["roma_dinov2_small.pt"], backbone)
    return str(checkpoint), str(backbone)


def equivalence_roma(device: torch.device) -> list[tuple]:
    from matchers.roma.matcher import RomaMatcher

    io = torch.load(REFERENCE / "roma_reduced.pt", weights_only=True)
    images = [
        (io[f"input.image{i}_rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        for i in (0, 1)
    ]
    results = []
    with tempfile.TemporaryDirectory() as folder:
        checkpoint, backbone = roma_files(Path(folder))
        for label, where, fp16 in precisions(device):
            matcher = RomaMatcher(
                weights=checkpoint, dinov2_weights=backbone, network=REDUCED_ROMA,
                device=str(where), amp=fp16, seed=1234,
            )  # fmt: skip
            matches = matcher.match(*images)
            results.append((label, torch.from_numpy(np.hstack([matches.kpts0, matches.kpts1]))))
    return results


@torch.inference_mode()
def median_ms(model, arguments: list, device: torch.device, fp16: bool, repeats: int) -> float:
    """Median wall milliseconds of ``model(*arguments)`` after one warm-up, synchronising
    the GPU."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    times = []
    for index in range(repeats + 1):
        sync()
        start = time.perf_counter()
        with autocast(device, fp16):
            model(*arguments)
        sync()
        if index:
            times.append(1000 * (time.perf_counter() - start))
    return statistics.median(times)


def speed(device: torch.device, size: tuple[int, int], repeats: int, quick: bool) -> list[tuple]:
    """(model, precision, ms or a reason) at ``size``: the networks only, as the paper times."""
    from matchers.eloftr import build_model
    from matchers.roma.network import RomaNetwork

    pair = test_pair(*size)
    grey = [torch.from_numpy(im.mean(axis=2, dtype=np.float32) / 255)[None, None] for im in pair]
    rgb = [torch.from_numpy(im.astype(np.float32) / 255).permute(2, 0, 1) for im in pair]
    torch.manual_seed(0)
    builders = {
        "ELoFTR": (lambda: build_model(REFERENCE / "eloftr_random.ckpt"), grey, (0.1,)),
        "ROMA": (lambda: RomaNetwork(REDUCED_ROMA if quick else None).eval().fuse(), rgb, ()),
    }
    rows = []
    for name, (build, images, extra) in builders.items():
        try:
            model = build().to(device)
            arguments = [image.to(device) for image in images] + list(extra)
            for fp16 in (False, True) if device.type == "cuda" else (False,):
                ms = median_ms(model, arguments, device, fp16, repeats)
                rows.append((name, "fp16 autocast" if fp16 else "fp32", f"{ms:.0f}"))
            del model
        except torch.cuda.OutOfMemoryError:
            rows.append((name, "-", "out of GPU memory"))
        if device.type == "cuda":
            torch.cuda.empty_cache()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--quick", action="store_true", help="small sizes, to test the script")
    args = parser.parse_args()
    device = resolve_device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"device: {name}, torch {torch.__version__}\n")
    print("| model | run | matches | max coordinate difference from the CPU (px) |")
    print("|---|---|---|---|")
    for model, check in (("ELoFTR", equivalence_eloftr), ("ROMA", equivalence_roma)):
        results = check(device)
        reference = results[0][1].numpy()
        for label, rows in results:
            print(f"| {model} | {label} | {len(rows)} | {difference(rows.numpy(), reference)} |")
    size = (320, 256) if args.quick else (640, 480)
    repeats = 1 if args.quick else args.repeats
    print(f"\n{size[0]}x{size[1]} pair, median of {repeats} after a warm-up\n")
    print("| model | precision | ms per pair | paper, RTX 3090 (ms) |")
    print("|---|---|---|---|")
    for model, precision, ms in speed(device, size, repeats, args.quick):
        print(f"| {model} | {precision} | {ms} | {PAPER_MS[model]} |")


if __name__ == "__main__":
    main()
