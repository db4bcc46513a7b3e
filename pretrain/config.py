"""Training configuration: dataclasses with a comment per key, read from JSON files.

A config file may name another with ``"extends": "base.json"`` (relative to itself);
its keys then override the base's, nested sections key by key, so a variant is a small
file of differences.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .depth import DepthWarpConfig
from .homography import HomographyConfig
from .losses import LossConfig


@dataclass(frozen=True)
class DataConfig:
    """Where pairs come from and how they are mixed."""

    root: str = "../shared/data/train"  # training data folder (relative to the working dir)
    crop: int = 256  # side of the square training crops (multiple of 32)
    weights: dict = field(  # mixture weight per source (0 or absent: unused)
        default_factory=lambda: {"homography": 0.6, "depth": 0.25, "video": 0.15}
    )
    image_folders: tuple = ("images",)  # folders under root searched for single images
    homography: HomographyConfig = HomographyConfig()  # random warp ranges (source i)
    depth_scenes: tuple = ()  # RGB-D scenes: {"path", "layout", "depth_scale", "K"} (source ii)
    depth_max_gap: int = 2  # frames apart at most in a depth pair
    depth_warp: DepthWarpConfig = DepthWarpConfig()  # e_d and e_c thresholds
    video: tuple = ()  # {"pairs": pairs.npz (relative to working dir), "frames": under root}
    video_min_matches: int = 20  # tracked matches a video pair needs to be used
    # aligned modality folders (source iv): {"path": under root, "modalities": [A, B] (its
    # subfolders, files of equal names), "validation": [scenes held out of training]}
    paired: tuple = ()
    paired_split: str = "train"  # scenes the paired source draws: "train" or "validation"


@dataclass(frozen=True)
class StimulusConfig:
    """Cross-modal stimulus on image 1 of a pair (see ``pretrain.stimulus``)."""

    probability: float = 0.5  # chance that a pair gets one
    weights: dict = field(  # generator name (or "module:function") -> relative weight
        default_factory=lambda: {
            "thermal": 1.0,
            "night": 1.0,
            "depth": 1.0,
            "edges": 1.0,
            "map": 1.0,
            "remap": 1.0,
        }
    )
    swap: float = 0.5  # chance that the images then exchange roles
    skip_sources: tuple = ("paired",)  # sources already cross-modal: no stimulus on their pairs


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with linear warm-up and cosine decay."""

    steps: int = 1000  # optimiser steps in all
    batch_size: int = 4  # pairs per step
    lr: float = 2e-3  # peak learning rate
    min_lr_ratio: float = 0.05  # final learning rate / peak
    warmup_steps: int = 50  # linear warm-up from 10% of the peak
    weight_decay: float = 0.1  # AdamW decoupled weight decay
    clip: float = 0.5  # gradient-norm clipping (ELoFTR: 0.5)
    max_fine_matches: int = 128  # ground-truth coarse matches per pair sent to the fine stage


@dataclass(frozen=True)
class RunConfig:
    """Bookkeeping."""

    seed: int = 0  # seeds the model's initialisation and every step's data
    device: str = "cpu"  # torch device ("cpu", "cuda", "cuda:1")
    init: str = ""  # weights (.safetensors) to start from instead of a random initialisation
    log_every: int = 10  # steps between progress lines
    checkpoint_every: int = 100  # steps between checkpoints (and one at the end)
    sample_every: int = 100  # steps between logged sample pairs (PNG with GT matches)
    validate_every: int = 0  # steps between model-selection scores (pretrain.selection; 0: none)


@dataclass(frozen=True)
class TrainConfig:
    model: dict = field(default_factory=dict)  # overrides of matchers.eloftr.MODEL_CONF
    data: DataConfig = DataConfig()
    stimulus: StimulusConfig = StimulusConfig()
    loss: LossConfig = LossConfig()
    optim: OptimConfig = OptimConfig()
    run: RunConfig = RunConfig()


def _build(cls, values: dict[str, Any]):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} key(s) {unknown}; known: {sorted(fields)}")
    kwargs = {}
    for name, value in values.items():
        default = fields[name].default
        if dataclasses.is_dataclass(default):
            kwargs[name] = _build(type(default), value)
        elif isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def _merge(base: dict, override: dict) -> dict:
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict) and key != "weights":
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def read_raw(path: Path) -> dict:
    """The file's keys with its ``extends`` chain resolved."""
    raw = json.loads(Path(path).read_text())
    parent = raw.pop("extends", None)
    if parent:
        raw = _merge(read_raw(Path(path).parent / parent), raw)
    return raw


def load_config(path: Path, overrides: dict | None = None) -> TrainConfig:
    """A TrainConfig from a JSON file (and optional nested overrides)."""
    return _build(TrainConfig, _merge(read_raw(path), overrides or {}))


def to_dict(config: TrainConfig) -> dict:
    """Plain JSON-ready dict of a config (written next to every run)."""
    return json.loads(json.dumps(dataclasses.asdict(config)))
