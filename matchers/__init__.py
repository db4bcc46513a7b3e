"""Matching core: the Matches type, image input and preparation, the matcher registry and
models, geometry, the pair pipeline and its settings, metrics, rendering and exports.
Knows nothing of the app, rerun or viser."""

from .imageio import ImageLoadError, LoadedImage, load_image
from .registry import DEFAULT_MATCHER, REGISTRY, MatcherCache, create_matcher, get_info
from .types import Matches

__all__ = [
    "DEFAULT_MATCHER",
    "REGISTRY",
    "ImageLoadError",
    "LoadedImage",
    "MatcherCache",
    "Matches",
    "create_matcher",
    "get_info",
    "load_image",
]
