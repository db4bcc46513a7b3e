"""Data source (iv): real pixel-aligned pairs of two modalities (visible / thermal, ...)
under the homography source's random warps. Per sample one modality, chosen at random,
gives image 0 (the crop) and its partner image 1 (the same crop warped), so the flows are
exact up to the pair's own alignment.

A dataset is a folder with one subfolder per modality holding files of equal names,
``<scene>_<frame>.<ext>``; the scene (the name up to its last underscore) is the unit of
the train/validation split, so frames of one scene never land on both sides.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from matchers.imageio import load_image
from matchers.prepare import IMAGE_SUFFIXES

from .homography import HomographyConfig, homography_pair
from .pair import TrainPair

SPLITS = ("train", "validation")


def scene_of(path: Path) -> str:
    """The scene of ``<scene>_<frame>.<ext>`` (the whole stem when it has no underscore)."""
    return path.stem.rpartition("_")[0] or path.stem


def aligned_files(folder: Path, modalities: Sequence[str]) -> tuple[list, list]:
    """(A, B) path pairs of the files both modality subfolders hold, sorted by name, and the
    names only one of them holds."""
    if len(modalities) != 2:
        raise ValueError(f"a paired entry names two modality folders, not {list(modalities)}")
    missing = [str(folder / m) for m in modalities if not (folder / m).is_dir()]
    if missing:
        raise FileNotFoundError(
            f"paired source: no folder {missing}; check data.root and the entry's path"
        )
    first, second = (
        {p.name: p for p in (folder / m).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
        for m in modalities
    )
    common = sorted(set(first) & set(second))
    return [(first[n], second[n]) for n in common], sorted(set(first) ^ set(second))


def split_pairs(pairs: list, validation: Iterable[str], split: str) -> list:
    """The pairs of the validation scenes (``split="validation"``) or of all others
    (``"train"``). A validation scene the pairs do not hold is an error (a typo would
    otherwise train on it)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; known: {SPLITS}")
    held = set(validation)
    unknown = sorted(held - {scene_of(a) for a, _ in pairs})
    if unknown:
        raise ValueError(f"validation scene(s) {unknown} not among the pairs")
    return [p for p in pairs if (scene_of(p[0]) in held) == (split == "validation")]


class PairedSource:
    """Random aligned pairs from a list of (A, B) files, each under a random homography in
    a random direction (A -> B or B -> A)."""

    name = "paired"

    def __init__(self, pairs: list, size: int, conf: HomographyConfig | None = None):
        if not pairs:
            raise ValueError("the paired source needs at least one aligned pair")
        self.pairs, self.size, self.conf = list(pairs), size, conf or HomographyConfig()

    def sample(self, rng: np.random.Generator) -> TrainPair:
        first, second = self.pairs[rng.integers(len(self.pairs))]
        if rng.random() < 0.5:  # either modality is the one warped
            first, second = second, first
        image, partner = load_image(first).rgb, load_image(second).rgb
        pair = homography_pair(image, rng, self.size, self.conf, partner=partner)
        return dataclasses.replace(pair, source=self.name)


def build_paired(root: Path, entries, split: str, size: int, conf: HomographyConfig):
    """The source of every entry's pairs in ``split`` and its manifest: per entry the
    files used, the held-out scenes and the names without a partner."""
    used, manifest = [], []
    for entry in entries:
        pairs, unmatched = aligned_files(root / entry["path"], entry["modalities"])
        chosen = split_pairs(pairs, entry.get("validation", ()), split)
        used += chosen
        manifest.append(
            {
                **entry,
                "split": split,
                "pairs": [a.name for a, _ in chosen],
                "scenes": sorted({scene_of(a) for a, _ in chosen}),
                "unmatched": unmatched,
            }
        )
    return PairedSource(used, size, conf), manifest
