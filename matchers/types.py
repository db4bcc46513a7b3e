"""The one result type every matcher returns.

Coordinates are pixels of the ORIGINAL images, (x, y), with (0, 0) the centre of
the top-left pixel (OpenCV convention). Row i of ``kpts0`` corresponds to row i of
``kpts1``. Image 0 is the source ("moving"), image 1 the target ("fixed").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The coordinate convention, as every file we write states it.
CONVENTION = (
    "pixels of the original images, (x, y), (0, 0) = centre of the top-left pixel; "
    "image 0 is the source (moving), image 1 the target (fixed)"
)


def _readonly(array, name: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    """A private read-only float32 copy of ``array`` with shape (N, *shape_tail)."""
    values = np.array(array, dtype=np.float32)
    if values.size == 0:
        values = values.reshape((0, *shape_tail))
    if values.shape[1:] != shape_tail or values.ndim != 1 + len(shape_tail):
        raise ValueError(f"{name} must have shape {('N', *shape_tail)}, got {np.shape(array)}")
    values.setflags(write=False)
    return values


@dataclass(frozen=True, eq=False)
class Matches:
    """Corresponding points between image 0 and image 1.

    Attributes:
        kpts0: (N, 2) float32, points in image 0 (original pixels, x, y).
        kpts1: (N, 2) float32, the corresponding points in image 1.
        confidence: (N,) float32 in [0, 1], higher is more reliable.
        warp: optional (H0, W0, 2) float32 dense map: for each pixel of image 0 its
            position in image 1 (original pixels of image 1), for dense matchers.
        certainty: optional (H0, W0) float32 in [0, 1], confidence of ``warp``.
    """

    kpts0: np.ndarray
    kpts1: np.ndarray
    confidence: np.ndarray
    warp: np.ndarray | None = None
    certainty: np.ndarray | None = None

    def __post_init__(self):
        kpts0 = _readonly(self.kpts0, "kpts0", (2,))
        kpts1 = _readonly(self.kpts1, "kpts1", (2,))
        confidence = _readonly(self.confidence, "confidence", ())
        if not len(kpts0) == len(kpts1) == len(confidence):
            raise ValueError(
                f"kpts0, kpts1 and confidence differ in length: "
                f"{len(kpts0)}, {len(kpts1)}, {len(confidence)}"
            )
        object.__setattr__(self, "kpts0", kpts0)
        object.__setattr__(self, "kpts1", kpts1)
        object.__setattr__(self, "confidence", confidence)

    @classmethod
    def empty(cls) -> Matches:
        """A valid result with zero matches."""
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.kpts0)

    @property
    def is_dense(self) -> bool:
        return self.warp is not None

    def subset(self, selection) -> Matches:
        """Matches picked by a boolean mask or an index array; dense fields are kept."""
        return Matches(
            self.kpts0[selection],
            self.kpts1[selection],
            self.confidence[selection],
            self.warp,
            self.certainty,
        )

    def above(self, threshold: float) -> Matches:
        """Matches whose confidence is at least ``threshold``."""
        return self.subset(self.confidence >= threshold)

    def strongest(self, k: int | None) -> Matches:
        """The ``k`` most confident matches, most confident first (all when k is None)."""
        order = np.argsort(-self.confidence, kind="stable")
        return self.subset(order if k is None else order[: max(k, 0)])
