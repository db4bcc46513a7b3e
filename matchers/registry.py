"""The one list of matchers. The CLI choices, the app's dropdown, the docs table and
the parametrised tests all read ``REGISTRY``; models are imported only when built."""

from __future__ import annotations

import importlib
import threading
from collections import OrderedDict
from collections.abc import Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .base import Matcher

DEFAULT_MATCHER = "eloftr-tiny"
# The small ELoFTR trained by ``matchanything train`` (configs/train/tiny-orientation.json,
# then tiny-orientation-finetune.json; see assets/eloftr_tiny/README.md).
TINY_ELOFTR = Path(__file__).resolve().parents[1] / "assets" / "eloftr_tiny" / "model.safetensors"


@dataclass(frozen=True)
class MatcherInfo:
    """What the UI and the docs need to know about a matcher.

    Attributes:
        name: registry key, used on the command line.
        display_name: human-readable name.
        kind: "sparse", "semi-dense" or "dense".
        target: "module:Class" of the implementation, imported on first use.
        overrides: options that define this entry on top of the class defaults.
        description: one line for the docs and the UI.
        weights: "module:ATTRIBUTE" of its ``WeightsSpec`` (or ``WeightsBundle``) when it
            needs checkpoint files.
        cpu_seconds: typical time per pair on a 2-core CPU when it is long (the app warns
            before such a run); None for matchers that take about a second or less.
    """

    name: str
    display_name: str
    kind: str
    target: str
    description: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    weights: str | None = None
    cpu_seconds: float | None = None

    @property
    def needs_weights(self) -> bool:
        return self.weights is not None

    def matcher_class(self) -> type[Matcher]:
        module, _, attribute = self.target.partition(":")
        return getattr(importlib.import_module(module), attribute)

    def default_conf(self) -> dict[str, Any]:
        """The complete options of this entry, as a fresh dict."""
        return {**self.matcher_class().DEFAULT_CONF, **self.overrides}

    def missing_weights(self) -> str | None:
        """None when usable; else the message that says which file to put where."""
        if self.weights is None:
            return None
        from .weights import WeightsError

        module, _, attribute = self.weights.partition(":")
        try:
            getattr(importlib.import_module(module), attribute).locate()
        except WeightsError as error:
            return str(error)
        return None

    def create(self, **overrides: Any) -> Matcher:
        return self.matcher_class()(**{**self.overrides, **overrides})


def _entries(*infos: MatcherInfo) -> Mapping[str, MatcherInfo]:
    return MappingProxyType({info.name: info for info in infos})


REGISTRY: Mapping[str, MatcherInfo] = _entries(
    MatcherInfo(
        name="sift",
        display_name="SIFT",
        kind="sparse",
        target="matchers.classical:SiftMatcher",
        description="Difference-of-Gaussians keypoints, SIFT descriptors, ratio test + mutual NN.",
    ),
    MatcherInfo(
        name="rootsift",
        display_name="RootSIFT",
        kind="sparse",
        target="matchers.classical:SiftMatcher",
        overrides={"root_sift": True},
        description="SIFT with Hellinger-normalised descriptors.",
    ),
    MatcherInfo(
        name="orb",
        display_name="ORB",
        kind="sparse",
        target="matchers.classical:OrbMatcher",
        description="FAST corners with rotated BRIEF, Hamming distance.",
    ),
    MatcherInfo(
        name="akaze",
        display_name="AKAZE",
        kind="sparse",
        target="matchers.classical:AkazeMatcher",
        description="Nonlinear scale space with binary M-LDB descriptors.",
    ),
    MatcherInfo(
        name="matchanything-eloftr",
        display_name="MatchAnything-ELoFTR",
        kind="semi-dense",
        target="matchers.eloftr:ELoFTRMatcher",
        weights="matchers.eloftr:WEIGHTS",
        description="The paper's EfficientLoFTR after MatchAnything pre-training (official "
        "checkpoint).",
    ),
    MatcherInfo(
        name="matchanything-roma",
        display_name="MatchAnything-ROMA",
        kind="dense",
        target="matchers.roma.matcher:RomaMatcher",
        weights="matchers.roma.matcher:WEIGHTS",
        cpu_seconds=45.0,
        description="The paper's RoMa (DINOv2 + VGG19, dense warp and certainty) after "
        "MatchAnything pre-training (official checkpoint + DINOv2 ViT-L/14); slow on a CPU.",
    ),
    MatcherInfo(
        name="eloftr-tiny",
        display_name="ELoFTR-tiny (ours)",
        kind="semi-dense",
        target="matchers.eloftr:ELoFTRMatcher",
        overrides={
            "weights": str(TINY_ELOFTR),
            "resize_max": 640,
            "model": {"npe": (224, 224, 640, 640)},  # RoPE: trained on 224 crops, run at 640
        },
        description="The default: a 0.9 M-parameter ELoFTR on a gradient-orientation input, "
        "pre-trained on a CPU with the MatchAnything recipe in miniature (weights in "
        "assets/); registers many cross-modal pairs that SIFT, ORB and AKAZE do not.",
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


MODEL_CACHE_BYTES = 2 * 2**30  # loaded networks kept at most (MatchAnything-ROMA: 1.6 GB)


class MatcherCache:
    """A small thread-safe LRU of loaded matchers, keyed by name and build options, bounded
    by ``capacity`` entries and by ``max_bytes`` of network tensors (the newest entry is
    kept whatever its size).

    Run-time options (resolution, thresholds, caps) never reload a model: ``get`` returns
    the loaded matcher ``configured`` with them. A model loads once per key, outside the
    cache's lock (one future per key), so a slow load blocks only the requests that wait for
    that same model. ``loads`` counts the models built. ``device`` is where matchers with a
    network run unless a request names one; the resolved device is part of the key.
    """

    def __init__(
        self, capacity: int = 3, device: str | None = None, max_bytes: int = MODEL_CACHE_BYTES
    ):
        self.capacity = capacity
        self.max_bytes = max_bytes
        self.device = device
        self.loads = 0
        self._lock = threading.Lock()
        self._items: OrderedDict[tuple, Future] = OrderedDict()

    def get(self, name: str, **options: Any) -> Matcher:
        info = get_info(name)
        build_keys = info.matcher_class().BUILD_KEYS
        build = {k: v for k, v in options.items() if k in build_keys}
        if "device" in build_keys:  # keyed on where it runs, "auto" resolved
            from .devices import resolve_device

            named = build.get("device") or self.device or info.default_conf()["device"]
            build["device"] = str(resolve_device(named))
        run_time = {k: v for k, v in options.items() if k not in build_keys}
        key = (name, tuple(sorted((k, repr(v)) for k, v in build.items())))
        with self._lock:
            future = self._items.get(key)
            owner = future is None
            if owner:
                future = self._items[key] = Future()
                self.loads += 1
                self._evict()
            else:
                self._items.move_to_end(key)
        if owner:
            try:
                future.set_result(create_matcher(name, **build))
            except BaseException as error:
                with self._lock:
                    self._items.pop(key, None)
                future.set_exception(error)
            else:
                with self._lock:
                    self._evict()
        matcher = future.result()
        return matcher.configured(**run_time) if run_time else matcher

    def held_bytes(self) -> int:
        """Bytes of the networks of the loaded entries."""
        return sum(self._bytes(future) for future in list(self._items.values()))

    @staticmethod
    def _bytes(future: Future) -> int:
        if not future.done() or future.exception() is not None:
            return 0
        return future.result().memory_bytes()

    def _evict(self) -> None:
        """Drop the least recently used finished entries beyond ``capacity`` or
        ``max_bytes``, never the newest (their models are freed once no request holds
        them; cached GPU memory is handed back)."""
        devices = set()
        held = self.held_bytes()
        older = list(self._items.items())[:-1]
        for key in [key for key, future in older if future.done()]:
            if len(self._items) <= self.capacity and held <= self.max_bytes:
                break
            dropped = self._items.pop(key)
            held -= self._bytes(dropped)
            if dropped.exception() is None:
                devices.add(str(dropped.result().device))
            del dropped  # no reference left here when the memory is handed back
        if devices - {"cpu"}:
            from .devices import release_memory

            release_memory(devices)
