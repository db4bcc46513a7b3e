"""A project's landmarks as an evaluation data set, scored by the one evaluator.

Planar models score the transfer error at the landmarks (success rate and AUC at
5/10/20 px, and ANHIR rTRE with the target image's diagonal or the imported table's);
the fundamental model scores the symmetric epipolar distance at the landmarks.
"""

from __future__ import annotations

import math

from evaluation.datasets import Dataset, EvalPair

from .project import image_path, pair_points
from .store import LandmarkStore, StoreError

PROJECT_MODELS = ("affine", "homography", "fundamental")


def project_model(store: LandmarkStore, project: str) -> str:
    """The model ``project`` is scored with: the one recorded for it (an imported data
    set's) when it is one of ``PROJECT_MODELS``, else affine."""
    model = store.project_model(project)
    return model if model in PROJECT_MODELS else "affine"


def project_dataset(store: LandmarkStore, project: str, model: str = "affine") -> Dataset:
    """Every pair of ``project`` with at least one landmark."""
    if model not in PROJECT_MODELS:
        raise StoreError(f"model {model!r} is not one of {PROJECT_MODELS}")
    pairs = []
    for pair in store.pairs(project):
        points0, points1 = pair_points(store, pair.id)
        if not len(points0):
            continue
        target = store.image_record(pair.image1)
        pairs.append(
            EvalPair(
                name=pair.name,
                path0=image_path(store, pair.image0),
                path1=image_path(store, pair.image1),
                points0=points0,
                points1=points1,
                diagonal1=pair.diagonal1 or math.hypot(target.width, target.height),
            )
        )
    if not pairs:
        raise StoreError(f"project {project!r} has no pair with landmarks")
    protocol = "epipolar" if model == "fundamental" else "landmarks"
    return Dataset(f"project/{project}", protocol, model, tuple(pairs))
