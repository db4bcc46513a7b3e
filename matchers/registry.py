"""The one list of matchers. The CLI choices, the app's dropdown, the docs table and
the parametrised tests all read ``REGISTRY``; models are imported only when built."""

from __future__ import annotations

import importlib
import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from .base import Matcher

DEFAULT_MATCHER = "sift"


@dataclass(frozen=True)
class MatcherInfo:
    """What the UI and the docs need to know about a matcher.

    Attributes:
        name: registry key, used on the command line.
        display_name: human-readable name.
        kind: "sparse", "semi-dense" or "dense".
        needs_weights: True when a checkpoint file must be present.
        target: "module:Class" of the implementation, imported on first use.
        overrides: options that define this entry on top of the class defaults.
        description: one line for the docs and the UI.
    """

    name: str
    display_name: str
    kind: str
    needs_weights: bool
    target: str
    overrides: Mapping[str, Any]
    description: str

    def matcher_class(self) -> type[Matcher]:
        module, _, attribute = self.target.partition(":")
        return getattr(importlib.import_module(module), attribute)

    def default_conf(self) -> dict[str, Any]:
        """The complete options of this entry, as a fresh dict."""
        return {**self.matcher_class().DEFAULT_CONF, **self.overrides}

    def create(self, **overrides: Any) -> Matcher:
        return self.matcher_class()(**{**self.overrides, **overrides})


def _entries(*infos: MatcherInfo) -> Mapping[str, MatcherInfo]:
    return MappingProxyType({info.name: info for info in infos})


REGISTRY: Mapping[str, MatcherInfo] = _entries(
    MatcherInfo(
        "sift",
        "SIFT",
        "sparse",
        False,
        "matchers.classical:SiftMatcher",
        {},
        "Difference-of-Gaussians keypoints, SIFT descriptors, ratio test + mutual NN.",
    ),
    MatcherInfo(
        "rootsift",
        "RootSIFT",
        "sparse",
        False,
        "matchers.classical:SiftMatcher",
        {"root_sift": True},
        "SIFT with Hellinger-normalised descriptors.",
    ),
    MatcherInfo(
        "orb",
        "ORB",
        "sparse",
        False,
        "matchers.classical:OrbMatcher",
        {},
        "FAST corners with rotated BRIEF, Hamming distance.",
    ),
    MatcherInfo(
        "akaze",
        "AKAZE",
        "sparse",
        False,
        "matchers.classical:AkazeMatcher",
        {},
        "Nonlinear scale space with binary M-LDB descriptors.",
    ),
)


def get_info(name: str) -> MatcherInfo:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown matcher {name!r}; choose one of {sorted(REGISTRY)}") from None


def create_matcher(name: str, **overrides: Any) -> Matcher:
    """A new matcher from the registry with options overridden."""
    return get_info(name).create(**overrides)


def markdown_table() -> str:
    """The docs table of matchers (the README embeds this text; a test keeps it in sync)."""
    lines = ["| name | matcher | kind | weights | description |", "|---|---|---|---|---|"]
    for info in REGISTRY.values():
        weights = "needs a checkpoint" if info.needs_weights else "none"
        lines.append(
            f"| `{info.name}` | {info.display_name} | {info.kind} | {weights} | "
            f"{info.description} |"
        )
    return "\n".join(lines)


class MatcherCache:
    """A small thread-safe LRU of built matchers, keyed by name and options.

    Long-lived processes (the app) hold one; building a model happens once per key
    even when several requests ask for it at the same time.
    """

    def __init__(self, capacity: int = 3):
        self.capacity = capacity
        self._lock = threading.Lock()
        self._items: OrderedDict[tuple, Matcher] = OrderedDict()

    def get(self, name: str, **overrides: Any) -> Matcher:
        key = (name, tuple(sorted(overrides.items())))
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
            matcher = create_matcher(name, **overrides)
            self._items[key] = matcher
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)
            return matcher
