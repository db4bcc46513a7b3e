"""The settings of one pair's registration, in one frozen object.

``MatchSettings`` holds everything that decides a result apart from the two images: the
matcher and its run-time options, the pre-alignment, the robust fit, the non-rigid step and
the cameras. The CLI and the app each build one in a single function, ``PairOutcome``
carries it (re-estimation is a ``replace``), and every export writes it as
``settings.json``, which ``from_dict`` reads back.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any

import numpy as np

from .geometry import MODELS, SUPPORTED_METHODS, EstimatorOptions
from .registry import DEFAULT_MATCHER, get_info

# How image 0 is brought near image 1 before matching: by the learning-free global alignment
# over any rotation, with verification (``prealign``), or not at all.
PREALIGNMENTS = ("global", "none")
REMOVED_PREALIGNMENT = "quarter-turns"  # older settings files may still name it
DEFAULT_PREALIGN = "global"
SETTINGS_VERSION = 1  # of the dict ``to_dict`` writes


def _camera(K) -> np.ndarray | None:
    if K is None:
        return None
    matrix = np.array(K, np.float64)
    if matrix.shape != (3, 3) or not np.isfinite(matrix).all():
        raise ValueError(f"intrinsics must be a finite 3x3 matrix, got shape {matrix.shape}")
    matrix.setflags(write=False)
    return matrix


@dataclass(frozen=True, eq=False)
class MatchSettings:
    """How a pair is registered.

    Attributes:
        matcher: registry name of the matcher.
        matcher_options: overrides of the matcher's options (e.g. ``resize_max``,
            ``match_threshold``, ``max_matches``); the registry's defaults fill the rest.
        estimator: the robust fit (model, method, threshold, confidence, iterations).
        prealign: one of ``PREALIGNMENTS``.
        nonrigid: warp with a B-spline deformation on top of an affine fit.
        K0, K1: 3x3 intrinsics of the two cameras (needed by the essential model).
    """

    matcher: str = DEFAULT_MATCHER
    matcher_options: Mapping[str, Any] = field(default_factory=dict)
    estimator: EstimatorOptions = field(default_factory=EstimatorOptions)
    prealign: str = DEFAULT_PREALIGN
    nonrigid: bool = False
    K0: np.ndarray | None = None
    K1: np.ndarray | None = None

    def __post_init__(self):
        info = get_info(self.matcher)  # a ValueError naming the choices when unknown
        unknown = sorted(set(self.matcher_options) - set(info.default_conf()))
        if unknown:
            raise ValueError(f"{self.matcher} has no option(s) {unknown}")
        estimator = self.estimator
        if estimator.model not in MODELS:
            raise ValueError(f"unknown model {estimator.model!r}; choose one of {MODELS}")
        if estimator.method not in SUPPORTED_METHODS[estimator.model]:
            raise ValueError(
                f"{estimator.model} supports {SUPPORTED_METHODS[estimator.model]}, "
                f"not {estimator.method!r}"
            )
        if self.prealign == REMOVED_PREALIGNMENT:
            raise ValueError(
                f"the {REMOVED_PREALIGNMENT} pre-alignment was removed: the default global "
                'pre-alignment searches every rotation; use prealign "global"'
            )
        if self.prealign not in PREALIGNMENTS:
            raise ValueError(f"unknown pre-alignment {self.prealign!r}; one of {PREALIGNMENTS}")
        object.__setattr__(self, "matcher_options", MappingProxyType(dict(self.matcher_options)))
        object.__setattr__(self, "K0", _camera(self.K0))
        object.__setattr__(self, "K1", _camera(self.K1))

    def with_estimator(self, **changes: Any) -> MatchSettings:
        """The same settings with fit options changed (model, method, threshold...)."""
        return replace(self, estimator=replace(self.estimator, **changes))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; ``from_dict`` gives the same settings back."""
        return {
            "version": SETTINGS_VERSION,
            "matcher": self.matcher,
            "matcher_options": dict(self.matcher_options),
            "estimator": asdict(self.estimator),
            "prealign": self.prealign,
            "nonrigid": self.nonrigid,
            "K0": None if self.K0 is None else self.K0.tolist(),
            "K1": None if self.K1 is None else self.K1.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MatchSettings:
        """Settings from ``to_dict``'s output; a ValueError says what does not fit."""
        if not isinstance(data, Mapping):
            raise ValueError("settings must be a JSON object")
        if data.get("version", SETTINGS_VERSION) != SETTINGS_VERSION:
            raise ValueError(f"settings version {data.get('version')} is not {SETTINGS_VERSION}")
        known = {f.name for f in fields(cls)} | {"version"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown settings {unknown}")
        estimator_keys = {f.name for f in fields(EstimatorOptions)}
        estimator = dict(data.get("estimator") or {})
        extra = sorted(set(estimator) - estimator_keys)
        if extra:
            raise ValueError(f"unknown estimator settings {extra}")
        values = {k: v for k, v in data.items() if k not in ("version", "estimator")}
        return cls(**values, estimator=EstimatorOptions(**estimator))
