"""MatchAnything-ELoFTR behind the common interface: the checkpoint, the run-time options
and the one mapping from network-input to original-image pixels."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch

from ..base import COMMON_CONF, Matcher
from ..devices import autocast, resolve_device
from ..prepare import resize_to, target_size, to_grey
from ..types import Matches
from ..weights import WeightsSpec, load_strict, read_state_dict
from .checkpoint import checkpoint_name
from .network import OFFICIAL_OFFSET, ELoFTR

DEFAULT_CONF: dict[str, Any] = {
    **COMMON_CONF,
    "resize_max": 832,  # longest edge the network sees (the paper's evaluation); upscales too
    "match_threshold": 0.1,  # coarse confidence threshold (MatchAnything default; >= 0.01)
    "mutual": False,  # mutual-nearest check on the coarse matrix (MatchAnything: off)
    "fuse_repvgg": True,  # fold RepVGG branches into single convolutions at load time
    "bf16": False,  # bfloat16 autocast (faster on CPUs with native bf16, less precise: bench/)
    "device": "cpu",  # where the model runs: cpu, cuda, mps or auto (CUDA, then MPS, then CPU)
    "amp": True,  # float16 autocast on CUDA, as the official code runs on a GPU (False: fp32)
    "weights": None,  # explicit checkpoint path (else $MATCHANYTHING_ELOFTR_WEIGHTS, cache)
    "model": None,  # architecture overrides on top of the checkpoint's stored conf (or MODEL_CONF)
}

# The matcher's lowest coarse threshold: above it, a cell of image 0 has at most 100
# candidates (its row softmax sums to 1), which bounds the matches the fine stage refines.
MIN_COARSE_THRESHOLD = 0.01

# Safetensors metadata key holding the architecture of a model trained by ``pretrain``.
CONF_METADATA_KEY = "eloftr_conf"

WEIGHTS = WeightsSpec(
    filename="matchanything_eloftr.ckpt",
    env_var="MATCHANYTHING_ELOFTR_WEIGHTS",
    # `matchanything weights download` names: the state-dict mirror, the transformers release
    alternatives=(
        "matchanything_eloftr.safetensors",
        "matchanything_eloftr_transformers.safetensors",
    ),
    published=(
        "the MatchAnything release (weights.zip linked from the README of "
        "github.com/zju3dv/MatchAnything, file weights/matchanything_eloftr.ckpt; also used by "
        "the Hugging Face space LittleFrog/MatchAnything) or the state-dict mirror "
        "vismatch/matchanything-eloftr on the Hugging Face hub"
    ),
)


def stored_conf(path) -> dict[str, Any]:
    """The architecture a safetensors checkpoint records in its metadata ({} if none)."""
    if str(path).endswith(".safetensors"):
        from safetensors import safe_open

        with safe_open(str(path), "pt") as handle:
            text = (handle.metadata() or {}).get(CONF_METADATA_KEY)
        return json.loads(text) if text else {}
    return {}


def build_model(
    weights: str | None = None, fuse: bool = True, model_conf: dict | None = None
) -> ELoFTR:
    """The network with a checkpoint (located via ``WEIGHTS``) loaded strictly: the
    official one (Lightning, plain or transformers layout), or one of ours whose
    architecture is stored in it, updated by ``model_conf``."""
    path = WEIGHTS.locate(weights)
    model = ELoFTR({**stored_conf(path), **(model_conf or {})})
    load_strict(model, read_state_dict(path), checkpoint_name, path.name)
    model.eval()
    return model.fuse() if fuse else model


def check_weights(path) -> None:
    """Load ``path`` strictly into the network it describes; a WeightsError if it does not fit."""
    build_model(path, fuse=False)


class ELoFTRMatcher(Matcher):
    """MatchAnything-ELoFTR behind the common interface (weights needed)."""

    DEFAULT_CONF = DEFAULT_CONF
    BUILD_KEYS = frozenset({"weights", "fuse_repvgg", "model", "device"})

    def __init__(self, **overrides: Any):
        super().__init__(**overrides)
        self.device = resolve_device(self.conf["device"])
        model = build_model(self.conf["weights"], self.conf["fuse_repvgg"], self.conf["model"])
        self.model = model.to(self.device)

    def _match(self, image0: np.ndarray, image1: np.ndarray) -> Matches:
        """Resize to ``resize_max`` (up or down), pad to multiples of 32 with masks, run the
        network, map its coordinates back to original pixels."""
        prepared = [self._prepare(image) for image in (image0, image1)]
        with (
            torch.inference_mode(),
            autocast(self.device, self.conf["amp"], self.conf["bf16"]),
        ):
            out = self.model(
                prepared[0][0],
                prepared[1][0],
                max(float(self.conf["match_threshold"]), MIN_COARSE_THRESHOLD),
                prepared[0][1],
                prepared[1][1],
                bool(self.conf["mutual"]),
            )
        points = [
            out[key].float().cpu().numpy() + OFFICIAL_OFFSET for key in ("mkpts0_f", "mkpts1_f")
        ]
        return Matches(
            prepared[0][2].to_original(points[0]),
            prepared[1][2].to_original(points[1]),
            out["mconf"].float().cpu().numpy(),
        )

    def _prepare(self, image: np.ndarray):
        grey = to_grey(image)
        height, width = grey.shape
        resized = resize_to(grey, target_size(width, height, self.conf["resize_max"], upscale=True))
        h, w = resized.image.shape
        padded_h, padded_w = -(-h // 32) * 32, -(-w // 32) * 32
        tensor = torch.zeros(1, 1, padded_h, padded_w, device=self.device)
        tensor[0, 0, :h, :w] = torch.from_numpy(resized.image.astype(np.float32) / 255.0)
        mask = None
        if (padded_h, padded_w) != (h, w):
            mask = torch.zeros(
                1, padded_h // 8, padded_w // 8, dtype=torch.bool, device=self.device
            )
            mask[0, : -(-h // 8), : -(-w // 8)] = True
        return tensor, mask, resized
