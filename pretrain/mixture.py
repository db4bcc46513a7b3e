"""Joint training: draw each pair from one of several sources with given weights."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import numpy as np

from .pair import TrainPair


class Source(Protocol):
    name: str

    def sample(self, rng: np.random.Generator) -> TrainPair: ...


class MixtureSampler:
    """Picks a source with probability proportional to its weight, then a pair from it.
    Sources with weight 0 are dropped; at least one must remain."""

    def __init__(self, sources: Mapping[str, Source], weights: Mapping[str, float]):
        unknown = sorted(set(weights) - set(sources))
        if unknown:
            raise ValueError(f"weights for unknown source(s) {unknown}")
        self.names = [n for n in sources if weights.get(n, 0.0) > 0]
        if not self.names:
            raise ValueError("no data source with a positive weight")
        self.sources = [sources[n] for n in self.names]
        total = sum(weights[n] for n in self.names)
        self.probabilities = np.array([weights[n] / total for n in self.names])

    def sample(self, rng: np.random.Generator) -> TrainPair:
        index = rng.choice(len(self.sources), p=self.probabilities)
        return self.sources[index].sample(rng)
