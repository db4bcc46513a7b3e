"""Cross-modal stimulus: pixel-aligned appearance changes substituted for one image of a
pair, so the ground truth stays valid while the modality changes.

The paper translates images with CycleGAN models (visible -> thermal, day -> night) and
renders DepthAnything depth. Those weights are not available here; these are hand-made
substitutes, each a plain function (image, depth, rng) -> image:
  thermal    heat-like: smooth, low texture, brightness from a random mix of inverted
             luminance and a blurred "emissivity" pattern, sensor noise
  thermal_fitted  the same family with the luminance inverted only in some regions, its
             parameter ranges fitted to real visible/thermal pairs
             (assets/stimulus/thermal_fitted.json, made by pretrain.stimulus_fit)
  night      low light: darkened with a gamma curve, blue cast, glowing bright spots, noise
  depth      the source's ground-truth depth rendered as grey (near bright); only where
             the pair has depth, else skipped
  edges      gradient magnitude, optionally inverted (sketch / edge-map modalities)
  map        posterised flat regions with a random palette and dark outlines (map-like)
  remap      a random non-monotonic intensity curve (contrast reversals across intensity
             ranges, as between MR and CT)
  speckle    radar-like: backscatter from surface roughness (smooth roads and water dark,
             edges and corners bright) times fully developed multiplicative speckle
             (Gamma, 2-6 looks), log-compressed as SAR products are displayed
  pseudocolour  low-resolution "uptake" (blurred, remapped intensity) shown through a
             colour map (jet, hot, rainbow, ...), as PET and SPECT slices are published;
             the matcher sees its non-monotonic luminance
A network plugs in as any callable with the same signature, named "module:function" in
the config (see ``resolve``).
"""

from __future__ import annotations

import functools
import importlib
import json
from collections.abc import Callable, Mapping
from pathlib import Path

import cv2
import numpy as np

from matchers.prepare import to_grey

from .pair import TrainPair

Generator = Callable[[np.ndarray, "np.ndarray | None", np.random.Generator], "np.ndarray | None"]


def _luminance(image: np.ndarray) -> np.ndarray:
    return to_grey(image).astype(np.float32) / 255.0


def _rgb(grey: np.ndarray) -> np.ndarray:
    values = (np.clip(grey, 0, 1) * 255 + 0.5).astype(np.uint8)
    return np.repeat(values[..., None], 3, axis=2)


def _noise(shape, rng, sigma) -> np.ndarray:
    return rng.normal(0.0, sigma, shape).astype(np.float32)


def thermal(image, depth, rng):
    grey = _luminance(image)
    size = int(rng.integers(1, 4)) * 2 + 1
    smooth = cv2.GaussianBlur(grey, (0, 0), size)
    emissivity = cv2.GaussianBlur(rng.random(grey.shape, np.float32), (0, 0), grey.shape[0] / 16)
    emissivity = (emissivity - emissivity.min()) / (np.ptp(emissivity) + 1e-6)
    mix = rng.uniform(0.2, 0.8)
    heat = mix * (1 - smooth) + (1 - mix) * emissivity
    heat = cv2.GaussianBlur(heat, (0, 0), rng.uniform(0.8, 2.0))
    heat = (heat - heat.min()) / (np.ptp(heat) + 1e-6)
    return _rgb(heat + _noise(grey.shape, rng, 0.02))


THERMAL_FITTED = Path(__file__).resolve().parents[1] / "assets" / "stimulus" / "thermal_fitted.json"

# thermal_ranged's parameters: name -> the widest range a fit may give it
THERMAL_BOUNDS = {
    "detail": (0.5, 8.0),  # sigma (px) of the blur that removes the luminance's fine texture
    "inverted": (0.0, 1.0),  # chance that a region's luminance is inverted
    "regions": (1.0, 8.0),  # polarity regions per side (rounded)
    "mix": (0.0, 1.0),  # weight of the luminance against the emissivity pattern
    "emissivity": (0.02, 0.25),  # sigma of the emissivity blobs, in image heights
    "blur": (0.3, 3.0),  # sigma (px) of the final blur
    "noise": (0.0, 0.08),  # sd of the sensor noise (intensities in [0, 1])
}


def thermal_ranged(image: np.ndarray, rng: np.random.Generator, ranges: Mapping) -> np.ndarray:
    """thermal with every parameter of THERMAL_BOUNDS drawn uniformly from its
    ``ranges[name] = (low, high)``: heat is luminance, inverted in a random subset of a
    regions x regions grid (blended bilinearly across cells), mixed with emissivity."""
    draw = {name: rng.uniform(*ranges[name]) for name in THERMAL_BOUNDS}
    grey = _luminance(image)
    smooth = cv2.GaussianBlur(grey, (0, 0), draw["detail"])
    cells = max(1, round(draw["regions"]))
    flipped = (rng.random((cells, cells)) < draw["inverted"]).astype(np.float32)
    flipped = cv2.resize(flipped, grey.shape[::-1], interpolation=cv2.INTER_LINEAR)
    luminance = flipped * (1 - smooth) + (1 - flipped) * smooth
    emissivity = rng.random(grey.shape, np.float32)
    emissivity = cv2.GaussianBlur(emissivity, (0, 0), grey.shape[0] * draw["emissivity"])
    emissivity = (emissivity - emissivity.min()) / (np.ptp(emissivity) + 1e-6)
    heat = draw["mix"] * luminance + (1 - draw["mix"]) * emissivity
    heat = cv2.GaussianBlur(heat, (0, 0), draw["blur"])
    heat = (heat - heat.min()) / (np.ptp(heat) + 1e-6)
    return _rgb(heat + _noise(grey.shape, rng, draw["noise"]))


@functools.cache
def fitted_thermal_ranges(path: Path = THERMAL_FITTED) -> dict:
    """The parameter ranges of a fitted thermal stimulus file."""
    return {k: tuple(v) for k, v in json.loads(Path(path).read_text())["ranges"].items()}


def thermal_fitted(image, depth, rng):
    return thermal_ranged(image, rng, fitted_thermal_ranges())


def night(image, depth, rng):
    rgb = image.astype(np.float32) / 255.0
    dark = rgb ** rng.uniform(1.8, 3.0) * rng.uniform(0.25, 0.5)
    dark *= np.array([0.7, 0.8, 1.0], np.float32)  # blue cast
    bright = np.clip((_luminance(image) - 0.8) / 0.2, 0, 1)
    glow = cv2.GaussianBlur(bright, (0, 0), rng.uniform(2.0, 6.0))[..., None]
    lit = dark + glow * np.array([1.0, 0.85, 0.5], np.float32)
    lit += _noise(lit.shape, rng, rng.uniform(0.01, 0.04))
    return (np.clip(lit, 0, 1) * 255 + 0.5).astype(np.uint8)


def depth_grey(image, depth, rng):
    if depth is None or not (depth > 0).any():
        return None
    inverse = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0)
    low, high = np.percentile(inverse[depth > 0], [2, 98])
    grey = np.where(depth > 0, (inverse - low) / max(high - low, 1e-6), 0.0)
    return _rgb(grey.astype(np.float32))


def edges(image, depth, rng):
    grey = cv2.GaussianBlur(_luminance(image), (0, 0), rng.uniform(0.5, 1.5))
    gx, gy = cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1)
    magnitude = np.sqrt(gx * gx + gy * gy)
    magnitude /= np.percentile(magnitude, 99) + 1e-6
    return _rgb(1 - magnitude if rng.random() < 0.5 else magnitude)


def map_like(image, depth, rng):
    smooth = cv2.bilateralFilter(image, 9, 60, 7)
    grey = _luminance(smooth)
    levels = int(rng.integers(3, 7))
    bins = np.quantile(grey, np.linspace(0, 1, levels + 1)[1:-1])
    labels = np.digitize(grey, bins)
    palette = rng.uniform(0.15, 1.0, (levels, 3)).astype(np.float32)
    out = palette[labels]
    outline = cv2.morphologyEx(labels.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3))) > 0
    out[outline] *= rng.uniform(0.0, 0.4)
    return (out * 255 + 0.5).astype(np.uint8)


def remap(image, depth, rng):
    grey = _luminance(image)
    knots = int(rng.integers(3, 7))
    curve = rng.random(knots + 1)
    lut = np.interp(np.linspace(0, 1, 256), np.linspace(0, 1, knots + 1), curve)
    return _rgb(lut[(grey * 255).astype(np.uint8)].astype(np.float32))


def speckle(image, depth, rng):
    grey = cv2.GaussianBlur(_luminance(image), (0, 0), 1.0)
    gx, gy = cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1)
    roughness = cv2.GaussianBlur(np.sqrt(gx * gx + gy * gy), (0, 0), rng.uniform(0.7, 2.0))
    roughness /= np.percentile(roughness, 99) + 1e-6
    mix = rng.uniform(0.5, 0.9)
    backscatter = mix * roughness + (1 - mix) * grey ** rng.uniform(1.0, 3.0) + 0.02
    looks = int(rng.integers(2, 7))
    intensity = backscatter * rng.gamma(looks, 1.0 / looks, grey.shape).astype(np.float32)
    gain = rng.uniform(5.0, 30.0)
    return _rgb(np.log1p(gain * intensity) / np.log1p(gain * np.percentile(intensity, 99.5)))


COLOUR_MAPS = (
    cv2.COLORMAP_JET,
    cv2.COLORMAP_HOT,
    cv2.COLORMAP_RAINBOW,
    cv2.COLORMAP_INFERNO,
    cv2.COLORMAP_PLASMA,
)


def pseudocolour(image, depth, rng):
    grey = cv2.GaussianBlur(_luminance(image), (0, 0), rng.uniform(1.0, 4.0))
    uptake = np.clip((grey - rng.uniform(0.0, 0.4)) / rng.uniform(0.4, 1.0), 0, 1)
    if rng.random() < 0.5:
        uptake = 1 - uptake
    indices = (uptake * 255 + 0.5).astype(np.uint8)
    bgr = cv2.applyColorMap(indices, COLOUR_MAPS[int(rng.integers(len(COLOUR_MAPS)))])
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


GENERATORS: Mapping[str, Generator] = {
    "thermal": thermal,
    "night": night,
    "depth": depth_grey,
    "edges": edges,
    "map": map_like,
    "remap": remap,
    "speckle": speckle,
    "pseudocolour": pseudocolour,
    "thermal_fitted": thermal_fitted,
}


def resolve(name: str) -> Generator:
    """A built-in generator by name, or a callable given as "package.module:function"."""
    if ":" in name:
        module, _, attribute = name.partition(":")
        return getattr(importlib.import_module(module), attribute)
    try:
        return GENERATORS[name]
    except KeyError:
        raise ValueError(f"unknown stimulus {name!r}; built in: {sorted(GENERATORS)}") from None


class Stimulus:
    """With probability ``probability``, replaces image 1 of a pair by one generator's
    output (chosen by ``weights``), keeping the warp's black border black. A generator
    that cannot apply (returns None, e.g. depth without depth) leaves the pair as is."""

    def __init__(self, probability: float, weights: Mapping[str, float]):
        self.probability = probability
        self.names = [n for n, w in weights.items() if w > 0]
        self.generators = [resolve(n) for n in self.names]
        total = sum(weights[n] for n in self.names) or 1.0
        self.weights = np.array([weights[n] / total for n in self.names])

    def __call__(self, pair: TrainPair, rng: np.random.Generator) -> tuple[TrainPair, str]:
        if not self.names or rng.random() >= self.probability:
            return pair, "none"
        index = rng.choice(len(self.names), p=self.weights)
        changed = self.generators[index](pair.image1, pair.depth1, rng)
        if changed is None:
            return pair, "none"
        if pair.valid1 is not None:
            changed = np.where(pair.valid1[..., None], changed, 0).astype(np.uint8)
        return (
            TrainPair(
                pair.image0, changed, pair.flow0, pair.flow1, pair.source, pair.depth1, pair.valid1
            ),
            self.names[index],
        )
