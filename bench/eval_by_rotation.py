"""SR@10 of an evaluation per band of its pairs' ground-truth rotation.

Reads the ``pairs.csv`` that ``matchanything eval --out DIR`` wrote and the datasets it ran
on, and prints, per dataset and matcher, SR@10 (% of pairs whose error is under 10 px) in each
20-degree band of the absolute in-plane rotation of the pair's ground truth
(matchers.geometry.decompose_planar), the bands of model_selection.py. Pairs without an error
(no estimate) count as failures.

    python bench/eval_by_rotation.py EVAL_OUT [EVAL_OUT ...] --data DATASET_FOLDER [...]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from model_selection import band_cells

from evaluation.datasets import discover
from matchers.geometry import decompose_planar


def rotations(folders: list[str]) -> dict[tuple[str, str], float]:
    """{(dataset name, pair name): absolute ground-truth rotation in degrees}."""
    found = {}
    for folder in folders:
        for dataset in discover(folder):
            for pair in dataset.pairs:
                if pair.H_0to1 is not None:
                    angle = abs(decompose_planar(pair.H_0to1).rotation_deg)
                    found[(dataset.name, pair.name)] = angle
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("evals", nargs="+", help="folders holding an evaluation's pairs.csv")
    parser.add_argument("--data", nargs="+", required=True, help="the dataset folders it ran on")
    args = parser.parse_args()
    angles = rotations(args.data)
    for folder in args.evals:
        with open(Path(folder) / "pairs.csv", newline="") as table:
            rows = list(csv.DictReader(table))
        groups: dict[tuple[str, str], list[tuple[float, float]]] = {}
        for row in rows:
            key = (row["dataset"], row["pair"])
            if key in angles:
                error = float(row["error_px"]) if row["error_px"] else float("inf")
                groups.setdefault((row["dataset"], row["matcher"]), []).append((angles[key], error))
        print(folder)
        for (dataset, matcher), errors in sorted(groups.items()):
            angle, error = np.array(errors).T
            print(f"  {dataset:24s} {matcher:14s} SR@10 by rotation: {band_cells(error, angle)}")


if __name__ == "__main__":
    main()
