"""The interface every matcher implements."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np

from .types import Matches

Progress = Callable[[float, str], None]  # progress(fraction done, what runs now)


class Cancelled(RuntimeError):
    """A run stopped at its user's request, raised from its progress callback."""


COMMON_CONF: Mapping[str, Any] = {
    "resize_max": 1600,  # longest edge of the copy the model sees (None: native resolution)
    "match_threshold": 0.0,  # minimum confidence kept, in [0, 1]
    "max_matches": None,  # keep at most this many, most confident first (None: all)
}


def merge_conf(defaults: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A new dict of ``defaults`` updated by ``overrides``; unknown keys are an error."""
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown}; known: {sorted(defaults)}")
    return {**defaults, **overrides}


class Matcher(ABC):
    """Finds corresponding points between two images.

    Subclasses set ``DEFAULT_CONF`` (a superset of ``COMMON_CONF``) and implement
    ``_match``, which works on copies resized per ``resize_max`` and maps its points
    back with ``Resized.to_original``; ``match`` applies the confidence threshold and
    the cap on matches.
    """

    DEFAULT_CONF: ClassVar[Mapping[str, Any]] = COMMON_CONF
    # Options read when the model is built (weights, architecture); every other option is
    # read at match time and may change with ``configured`` without reloading anything.
    BUILD_KEYS: ClassVar[frozenset[str]] = frozenset()
    # Where the model runs (a ``torch.device`` for matchers with a network; see ``devices``).
    device: Any = "cpu"

    def __init__(self, **overrides: Any):
        self.conf = merge_conf(self.DEFAULT_CONF, overrides)

    def memory_bytes(self) -> int:
        """Bytes of the parameters and buffers of the networks this matcher holds (0 for
        matchers without one)."""
        modules = [value for value in vars(self).values() if hasattr(value, "named_buffers")]
        return sum(
            tensor.numel() * tensor.element_size()
            for module in modules
            for tensor in (*module.parameters(), *module.buffers())
        )

    def configured(self, **overrides: Any) -> Matcher:
        """A copy with run-time options changed, sharing any loaded model."""
        rebuilt = sorted(set(overrides) & self.BUILD_KEYS)
        if rebuilt:
            raise ValueError(f"{rebuilt} are read when the model is built: create a new matcher")
        copy = object.__new__(type(self))
        copy.__dict__.update(self.__dict__)
        copy.conf = merge_conf(self.conf, overrides)
        return copy

    def match(
        self, image0: np.ndarray, image1: np.ndarray, progress: Progress | None = None
    ) -> Matches:
        """Match two images.

        Args:
            image0: (H0, W0, 3) uint8 RGB or (H0, W0) uint8 grey, the source image.
            image1: (H1, W1, 3) uint8 RGB or (H1, W1) uint8 grey, the target image.
            progress: told how far the run is by matchers whose run is long (dense ones).

        Returns:
            Matches in original pixels of each image, most confident first.
        """
        matches = (
            self._match(image0, image1)
            if progress is None
            else self._match_reporting(image0, image1, progress)
        )
        return matches.above(self.conf["match_threshold"]).strongest(self.conf["max_matches"])

    def match_pairs(
        self, images: list[np.ndarray], pairs: list[tuple[int, int]], progress=None
    ) -> dict[tuple[int, int], Matches]:
        """Matches of many pairs (i, j) of ``images``; a matcher may reuse work per image.
        ``progress(fraction, text)`` is called after each pair."""
        found = {}
        for done, (i, j) in enumerate(pairs):
            found[(i, j)] = self.match(images[i], images[j])
            if progress:
                progress((done + 1) / len(pairs), f"matched images {i} and {j}")
        return found

    @abstractmethod
    def _match(self, image0: np.ndarray, image1: np.ndarray) -> Matches:
        """Matches in original pixels of the two images, in any order."""

    def _match_reporting(self, image0: np.ndarray, image1: np.ndarray, progress: Progress):
        """``_match`` calling ``progress`` as it advances; long-running matchers override it."""
        return self._match(image0, image1)
