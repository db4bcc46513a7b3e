"""Landmark formats people already use, read and written as (N, 2) arrays.

ANHIR (BIRL) per-image CSV: header ",X,Y", an index column, then x, y. BigWarp landmarks
CSV: "Pt-<i>", "true"/"false" (active), moving x, y, fixed x, y. WxBS corrs.txt: rows
"x1 y1 x2 y2". JSON: our own record with the convention, image hashes and sizes.
Points are in the project's convention; the files are written without a shift, as the
datasets give them.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from matchers.types import CONVENTION


def read_anhir(path: Path) -> np.ndarray:
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    return np.array(
        [[float(r[1]), float(r[2])] for r in rows[1:] if len(r) >= 3], np.float64
    ).reshape(-1, 2)


def write_anhir(path: Path, points: np.ndarray) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["", "X", "Y"])
        for index, (x, y) in enumerate(np.asarray(points).reshape(-1, 2)):
            writer.writerow([index, repr(float(x)), repr(float(y))])


def read_bigwarp(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(moving points, fixed points) of the active rows."""
    with open(path, newline="") as handle:
        rows = [r for r in csv.reader(handle) if len(r) >= 6 and r[1].strip().lower() == "true"]
    values = np.array([[float(v) for v in r[2:6]] for r in rows], np.float64).reshape(-1, 4)
    return values[:, :2], values[:, 2:]


def write_bigwarp(path: Path, moving: np.ndarray, fixed: np.ndarray) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle, quoting=csv.QUOTE_ALL)
        for index, (m, f) in enumerate(
            zip(np.reshape(moving, (-1, 2)), np.reshape(fixed, (-1, 2)), strict=True)
        ):
            writer.writerow([f"Pt-{index}", "true", *(repr(float(v)) for v in (*m, *f))])


def read_corrs(path: Path) -> tuple[np.ndarray, np.ndarray]:
    table = np.loadtxt(path, ndmin=2).reshape(-1, 4)
    return table[:, :2], table[:, 2:]


def write_corrs(path: Path, points0: np.ndarray, points1: np.ndarray) -> None:
    np.savetxt(
        path, np.hstack([np.reshape(points0, (-1, 2)), np.reshape(points1, (-1, 2))]), fmt="%.17g"
    )


def write_json(
    path: Path, name: str, image0: dict, image1: dict, points0, points1, annotators
) -> None:
    """``image0``/``image1``: {"sha256", "width", "height", "path"}."""
    record = {
        "convention": CONVENTION,
        "pair": name,
        "image0": image0,
        "image1": image1,
        "landmarks": [
            {
                "x0": float(a[0]),
                "y0": float(a[1]),
                "x1": float(b[0]),
                "y1": float(b[1]),
                "annotator": who,
            }
            for a, b, who in zip(
                np.reshape(points0, (-1, 2)), np.reshape(points1, (-1, 2)), annotators, strict=True
            )
        ],
    }
    Path(path).write_text(json.dumps(record, indent=2))


def read_json(path: Path) -> dict:
    """The record with ``points0``/``points1`` (N, 2) arrays added."""
    record = json.loads(Path(path).read_text())
    landmarks = record["landmarks"]
    record["points0"] = np.array([[m["x0"], m["y0"]] for m in landmarks], np.float64).reshape(-1, 2)
    record["points1"] = np.array([[m["x1"], m["y1"]] for m in landmarks], np.float64).reshape(-1, 2)
    return record
