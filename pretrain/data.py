"""Builds the mixture of data sources a config asks for and lists what it used."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from matchers.prepare import IMAGE_SUFFIXES

from .config import DataConfig, StimulusConfig
from .depth import DepthSource, read_scene
from .homography import HomographySource
from .mixture import MixtureSampler
from .pair import TrainPair
from .paired import build_paired
from .stimulus import Stimulus
from .video_source import VideoSource


def image_files(root: Path, folders) -> list[Path]:
    """Every image file under root/<folder>, sorted."""
    found = []
    for folder in folders:
        found += [p for p in (root / folder).rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(found)


def build_sources(conf: DataConfig) -> tuple[dict, dict]:
    """The sources with a positive weight, and a manifest of the files behind them.
    A video entry whose pairs file is missing is skipped and noted in the manifest."""
    root = Path(conf.root)
    wanted = {name for name, weight in conf.weights.items() if weight > 0}
    sources, manifest = {}, {"root": str(root), "crop": conf.crop, "weights": conf.weights}
    if "homography" in wanted:
        files = image_files(root, conf.image_folders)
        sources["homography"] = HomographySource(files, conf.crop, conf.homography)
        manifest["homography_images"] = [str(p.relative_to(root)) for p in files]
    if "depth" in wanted:
        scenes = [
            read_scene(root / s["path"], s["layout"], s["depth_scale"], s.get("K"))
            for s in conf.depth_scenes
        ]
        sources["depth"] = DepthSource(scenes, conf.crop, conf.depth_max_gap, conf.depth_warp)
        manifest["depth_scenes"] = [
            {**s, "frames": len(frames)}
            for s, frames in zip(conf.depth_scenes, scenes, strict=True)
        ]
    if "video" in wanted:
        entries, skipped = [], []
        for entry in conf.video:
            pairs = Path(entry["pairs"])
            (entries if pairs.is_file() else skipped).append(entry)
        if entries:
            videos = {
                f"video{k}": VideoSource(
                    Path(e["pairs"]), root / e["frames"], conf.crop, conf.video_min_matches
                )
                for k, e in enumerate(entries)
            }
            sources["video"] = MixtureSampler(videos, dict.fromkeys(videos, 1.0))
            manifest["video"] = [
                {**e, "pairs_used": len(v.pairs)}
                for e, v in zip(entries, videos.values(), strict=True)
            ]
        manifest["video_skipped_missing"] = skipped
    if "paired" in wanted:
        sources["paired"], manifest["paired"] = build_paired(
            root, conf.paired, conf.paired_split, conf.crop, conf.homography
        )
    return sources, manifest


class PairFactory:
    """Draws a pair from the mixture, applies the stimulus (except to the sources in
    ``skip_sources``), maybe swaps the images. Every draw comes from the generator passed
    in, so a step's pairs depend on nothing but its seed."""

    def __init__(self, data: DataConfig, stimulus: StimulusConfig):
        sources, self.manifest = build_sources(data)
        weights = {n: w for n, w in data.weights.items() if n in sources}
        self.sampler = MixtureSampler(sources, weights)
        self.stimulus = Stimulus(stimulus.probability, stimulus.weights)
        self.swap, self.skip = stimulus.swap, set(stimulus.skip_sources)

    def __call__(self, rng: np.random.Generator) -> tuple[TrainPair, str]:
        pair, applied = self.sampler.sample(rng), "none"
        if pair.source not in self.skip:
            pair, applied = self.stimulus(pair, rng)
        if rng.random() < self.swap:
            pair = pair.swapped()
        return pair, applied
