"""Evaluation datasets in the layouts of ``shared/data`` (see its README).

Every loader yields ``EvalPair``s whose ground truth is in the project's convention:
image 0 is the source, image 1 the target, ``H_0to1`` maps image-0 pixels to
image-1 pixels. Ground truth is taken as the files give it, without a half-pixel
shift, as the paper's evaluation does (on graf1 -> graf3 the GT agrees with OpenCV
keypoints better unshifted: median residual 0.80 px vs 0.80-0.89 px shifted).

Protocols:
  corners   mean distance of image 0's four corners under estimate vs GT (SRIF,
            Harvard, Oxford homographies)
  landmarks mean transfer error at GT landmarks, plus ANHIR rTRE (BIRL)
  epipolar  mean symmetric epipolar distance of GT correspondences under the
            estimated fundamental matrix (WxBS, 3D scenes)
"""

from __future__ import annotations

import csv
import math
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from matchers.prepare import IMAGE_SUFFIXES

from .formats import read_anhir, read_corrs

# Harvard protocol (paper supplement): random rotation, translation and scale of one side.
HARVARD_ROTATION_DEG = 50.0
HARVARD_TRANSLATION = 0.2  # fraction of the image size
HARVARD_SCALE = (0.75, 1.33)


@dataclass(frozen=True, eq=False)
class EvalPair:
    """One image pair with ground truth.

    Attributes:
        name: unique within its dataset.
        path0, path1: source and target image files.
        H_0to1: 3x3 GT transform (protocol "corners").
        points0, points1: (N, 2) GT landmarks or correspondences.
        synthetic_H1: when set, image 1 is ``path1`` warped by this 3x3 transform
            onto a canvas of its own size (Harvard: aligned pairs made unaligned).
        diagonal1: target image diagonal in pixels, for rTRE.
    """

    name: str
    path0: Path
    path1: Path
    H_0to1: np.ndarray | None = None
    points0: np.ndarray | None = None
    points1: np.ndarray | None = None
    synthetic_H1: np.ndarray | None = None
    diagonal1: float | None = None


@dataclass(frozen=True)
class Dataset:
    """A named set of pairs scored with one protocol and geometric model."""

    name: str
    protocol: str  # "corners", "landmarks" or "epipolar"
    model: str  # the geometric model fitted to the predicted matches
    pairs: tuple[EvalPair, ...]

    def select(self, positions: list[int] | None) -> Dataset:
        """The pairs at these 1-based positions (all when None)."""
        if positions is None:
            return self
        chosen = tuple(self.pairs[p - 1] for p in positions if 1 <= p <= len(self.pairs))
        return Dataset(self.name, self.protocol, self.model, chosen)


def parse_positions(text: str | None) -> list[int] | None:
    """ "1-10,12" -> [1, ..., 10, 12]; None or "" -> None (all pairs)."""
    if not text:
        return None
    positions: list[int] = []
    for part in text.split(","):
        match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not match:
            raise ValueError(f"bad pair selection {text!r}; use e.g. 1-10 or 1,3,5")
        first, last = int(match[1]), int(match[2] or match[1])
        positions.extend(range(first, last + 1))
    return positions


def _image(folder: Path, stem: str) -> Path:
    for suffix in IMAGE_SUFFIXES:
        candidate = folder / f"{stem}{suffix}"
        if candidate.exists():
            return candidate
    raise FileNotFoundError(f"no image {stem}.* in {folder}")


def load_srif(folder: Path) -> Dataset:
    """SRIF category: pair<i>_1, pair<i>_2 and gt_<i>.txt (2x3 affine, image 1 -> image 2)."""
    numbers = sorted(int(p.stem.split("_")[1]) for p in folder.glob("gt_*.txt"))
    pairs = tuple(
        EvalPair(
            name=f"pair{i}",
            path0=_image(folder, f"pair{i}_1"),
            path1=_image(folder, f"pair{i}_2"),
            H_0to1=np.vstack([np.loadtxt(folder / f"gt_{i}.txt").reshape(2, 3), [0, 0, 1]]),
        )
        for i in numbers
    )
    return Dataset(f"srif/{folder.name}", "corners", "affine", pairs)


def harvard_transform(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """A random similarity about the image centre with the paper's ranges."""
    angle = np.radians(rng.uniform(-HARVARD_ROTATION_DEG, HARVARD_ROTATION_DEG))
    scale = rng.uniform(*HARVARD_SCALE)
    shift = rng.uniform(-HARVARD_TRANSLATION, HARVARD_TRANSLATION, 2) * [width, height]
    centre = np.array([(width - 1) / 2, (height - 1) / 2])
    rotation = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    H = np.eye(3)
    H[:2, :2] = rotation
    H[:2, 2] = centre + shift - rotation @ centre
    return H


def load_harvard(folder: Path, seed: int = 0) -> Dataset:
    """Harvard set (e.g. CT-MRI/): <T>/<id>.png pixel-aligned with MRI/<id>.png.

    Image 0 is the <T> slice, image 1 the MRI slice warped by a random transform
    drawn from (seed, pair id), so the same seed gives the same pairs whatever
    subset is chosen; GT H_0to1 is that transform.
    """
    other = next(d for d in sorted(folder.iterdir()) if d.is_dir() and d.name != "MRI")
    ids = sorted(p.stem for p in other.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    pairs = []
    for identifier in ids:
        path1 = _image(folder / "MRI", identifier)
        height, width = cv2.imread(str(path1), cv2.IMREAD_UNCHANGED).shape[:2]
        rng = np.random.default_rng([seed, zlib.crc32(identifier.encode())])
        H = harvard_transform(width, height, rng)
        pairs.append(
            EvalPair(identifier, _image(other, identifier), path1, H_0to1=H, synthetic_H1=H)
        )
    return Dataset(f"harvard/{folder.name}", "corners", "affine", tuple(pairs))


def load_birl(table: Path) -> Dataset:
    """An ANHIR pair table (pairs-imgs-lnds_*.csv); source is image 0, target image 1."""

    def resolve(relative: str) -> Path:
        for base in (table.parent, table.parent.parent):
            if (base / relative).exists():
                return base / relative
        raise FileNotFoundError(f"{relative} (listed in {table}) not found")

    pairs = []
    with open(table, newline="") as handle:
        for row in csv.DictReader(handle):
            points0 = read_anhir(resolve(row["Source landmarks"]))
            points1 = read_anhir(resolve(row["Target landmarks"]))
            count = min(len(points0), len(points1))
            path1 = resolve(row["Target image"])
            diagonal = row.get("Image diagonal [pixels]")
            if not diagonal:
                height, width = cv2.imread(str(path1), cv2.IMREAD_UNCHANGED).shape[:2]
                diagonal = math.hypot(width, height)
            source = resolve(row["Source image"])
            pairs.append(
                EvalPair(
                    name=f"{source.stem}->{path1.stem}",
                    path0=source,
                    path1=path1,
                    points0=points0[:count],
                    points1=points1[:count],
                    diagonal1=float(diagonal),
                )
            )
    return Dataset(
        f"birl/{table.stem.removeprefix('pairs-imgs-lnds_')}", "landmarks", "affine", tuple(pairs)
    )


def _read_homography(path: Path) -> np.ndarray:
    if path.suffix == ".xml":
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        node = storage.getFirstTopLevelNode()
        matrix = node.mat()
        storage.release()
        return matrix.astype(np.float64)
    return np.loadtxt(path).reshape(3, 3)


def load_oxford(folder: Path) -> Dataset:
    """Oxford-style homographies: <name>_H1to<k>p (text) or H1to<k>p.xml, with
    images <name>_img<k>.* or <name><k>.*; each GT maps image 1 to image k."""
    pairs = []
    for gt in sorted(folder.iterdir()):
        match = re.fullmatch(r"(?:(.+)_)?H1to(\d+)p(\.xml)?", gt.name)
        if not match:
            continue
        prefix, k = match[1], match[2]
        stems = (
            [f"{prefix}_img1", f"{prefix}_img{k}"]
            if prefix
            else [f"{folder.name}1", f"{folder.name}{k}"]
        )
        pairs.append(
            EvalPair(
                name=f"{prefix or folder.name}1-{k}",
                path0=_image(folder, stems[0]),
                path1=_image(folder, stems[1]),
                H_0to1=_read_homography(gt),
            )
        )
    return Dataset(f"oxford/{folder.name}", "corners", "homography", tuple(pairs))


def load_wxbs(folder: Path) -> Dataset:
    """WxBS scenes below ``folder``: 01.*, 02.* and corrs.txt (x1 y1 x2 y2 rows)."""
    pairs = []
    for corrs in _wxbs_scenes(folder):
        scene = corrs.parent
        points0, points1 = read_corrs(corrs)
        pairs.append(
            EvalPair(
                name=str(scene.relative_to(folder)) if scene != folder else scene.name,
                path0=_image(scene, "01"),
                path1=_image(scene, "02"),
                points0=points0,
                points1=points1,
            )
        )
    return Dataset(f"wxbs/{folder.name}", "epipolar", "fundamental", tuple(pairs))


def _wxbs_scenes(folder: Path) -> list[Path]:
    """corrs.txt files in the folder, its scenes, or its categories' scenes."""
    return sorted(
        p for pattern in ("corrs.txt", "*/corrs.txt", "*/*/corrs.txt") for p in folder.glob(pattern)
    )


def _is_oxford(folder: Path) -> bool:
    return any(re.fullmatch(r"(?:.+_)?H1to\d+p(\.xml)?", p.name) for p in folder.iterdir())


def _is_harvard(folder: Path) -> bool:
    subfolders = {d.name for d in folder.iterdir() if d.is_dir()}
    return "MRI" in subfolders and len(subfolders) == 2


def discover(path: str | Path, seed: int = 0) -> list[Dataset]:
    """Datasets at or below ``path``, recognised by their layout."""
    folder = Path(path)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a folder")
    if any(folder.glob("gt_*.txt")):
        return [load_srif(folder)]
    if _is_harvard(folder):
        return [load_harvard(folder, seed)]
    tables = sorted(folder.glob("pairs-imgs-lnds_*.csv"))
    if tables:
        return [load_birl(table) for table in tables]
    if _is_oxford(folder):
        return [load_oxford(folder)]
    if _wxbs_scenes(folder):
        return [load_wxbs(folder)]
    found = []
    for child in sorted(d for d in folder.iterdir() if d.is_dir()):
        found.extend(discover(child, seed))
    return found
