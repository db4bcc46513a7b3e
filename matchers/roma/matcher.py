"""MatchAnything-ROMA behind the common interface: weights, the network, sampling and
the one mapping from normalised to original-image pixels."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..base import COMMON_CONF, Matcher, Progress
from ..devices import autocast, resolve_device
from ..prepare import as_rgb, resize_longest_edge
from ..types import Matches
from ..weights import WeightsBundle, WeightsSpec, load_strict, read_state_dict
from .network import RomaNetwork
from .sampling import threshold_balanced

DEFAULT_CONF: dict[str, Any] = {
    **COMMON_CONF,
    # Longest edge of the copy that is stretched to the network's fixed squares (560 and
    # 864): bounds the cost of the stretch; larger originals lose nothing the network sees.
    "resize_max": 1600,
    "match_threshold": 0.0,  # minimum certainty of a sampled match (zero ones always go)
    "num_samples": 5000,  # matches drawn from the dense warp (MatchAnything: 5000)
    "sample_threshold": 0.05,  # certainties above it count as 1 when drawing candidates
    "seed": 0,  # of the sampling's draws, so a pair always gives the same matches (None: fresh)
    "bf16": False,  # bfloat16 autocast (faster on AMX CPUs, slightly different output)
    "device": "cpu",  # where the network runs: cpu, cuda, mps or auto (CUDA, then MPS, then CPU)
    "amp": True,  # float16 autocast on CUDA, as MatchAnything's RoMa runs on a GPU (False: fp32)
    "weights": None,  # path of matchanything_roma.ckpt (else $MATCHANYTHING_ROMA_WEIGHTS, cache)
    "dinov2_weights": None,  # path of dinov2_vitl14_pretrain.pth (else $..._DINOV2_WEIGHTS, cache)
    "network": None,  # overrides of the network's size (``NETWORK_CONF``), for small test models
}

WEIGHTS = WeightsBundle(
    model="MatchAnything-ROMA",
    specs=(
        WeightsSpec(
            filename="matchanything_roma.ckpt",
            env_var="MATCHANYTHING_ROMA_WEIGHTS",
            alternatives=("matchanything_roma.safetensors",),  # the hub mirror's download
            published=(
                "the MatchAnything release (weights.zip linked from the README of "
                "github.com/zju3dv/MatchAnything, file weights/matchanything_roma.ckpt; also "
                "used by the Hugging Face space LittleFrog/MatchAnything) or the state-dict "
                "mirror vismatch/matchanything-roma on the Hugging Face hub"
            ),
        ),
        WeightsSpec(
            filename="dinov2_vitl14_pretrain.pth",
            env_var="MATCHANYTHING_DINOV2_WEIGHTS",
            published=(
                "Meta's DINOv2 release (github.com/facebookresearch/dinov2, ViT-L/14 backbone: "
                "https://dl.fbaipublicfiles.com/dinov2/dinov2_vitl14/dinov2_vitl14_pretrain.pth)"
            ),
        ),
    ),
)


def checkpoint_name(key: str) -> str:
    """A key of the official checkpoint (``matcher.model.encoder.cnn.*``,
    ``matcher.model.decoder.*``; the prefixes may be absent in plain state dicts) -> our
    module name (``cnn.*``, ``decoder.*``)."""
    for prefix in ("matcher.", "model."):
        key = key.removeprefix(prefix)
    return "cnn." + key.removeprefix("encoder.cnn.") if key.startswith("encoder.cnn.") else key


def build_network(
    weights: str | None = None,
    dinov2_weights: str | None = None,
    conf: dict | None = None,
    fuse: bool = True,
) -> RomaNetwork:
    """The network with both files (located via ``WEIGHTS``) loaded strictly. It is built
    on the meta device and adopts the loaded tensors, so no random init is computed."""
    checkpoint, backbone = WEIGHTS.locate([weights, dinov2_weights])
    with torch.device("meta"):
        network = RomaNetwork(conf)
    _load_checkpoint(network, checkpoint)
    _load_dinov2(network, backbone)
    network.eval()
    return network.fuse() if fuse else network


def _load_checkpoint(network: RomaNetwork, path) -> None:
    load_strict(
        network.trained_modules(), read_state_dict(path), checkpoint_name, path.name, assign=True
    )


def _load_dinov2(network: RomaNetwork, path) -> None:
    load_strict(network.dinov2, read_state_dict(path), lambda key: key, path.name, assign=True)


def check_checkpoint(path, conf: dict | None = None) -> None:
    """Load ``path`` strictly as the ROMA checkpoint (without DINOv2); a WeightsError if it
    does not fit."""
    with torch.device("meta"):
        network = RomaNetwork(conf)
    _load_checkpoint(network, path)


def check_dinov2(path, conf: dict | None = None) -> None:
    """Load ``path`` strictly as the DINOv2 backbone; a WeightsError if it does not fit."""
    with torch.device("meta"):
        network = RomaNetwork(conf)
    _load_dinov2(network, path)


def to_original_pixels(normalised: np.ndarray, width: int, height: int) -> np.ndarray:
    """(..., 2) normalised (x, y) with ``align_corners=False`` -> pixels of an image of
    ``width`` x ``height`` with (0, 0) the centre of the top-left pixel. Every copy the
    network saw is an axis-aligned stretch of the original, so this is the only mapping."""
    size = np.array([width, height], np.float64)
    return (size / 2 * (np.asarray(normalised, np.float64) + 1) - 0.5).astype(np.float32)


class RomaMatcher(Matcher):
    """MatchAnything-ROMA (dense; weights needed). ``confidence`` is the dense certainty
    of each sampled match; the official code reports the clipped value used for sampling
    (1.0 above ``sample_threshold``)."""

    DEFAULT_CONF = DEFAULT_CONF
    BUILD_KEYS = frozenset({"weights", "dinov2_weights", "network", "device"})

    def __init__(self, **overrides: Any):
        super().__init__(**overrides)
        self.device = resolve_device(self.conf["device"])
        network = build_network(
            self.conf["weights"], self.conf["dinov2_weights"], self.conf["network"]
        )
        self.network = network.to(self.device)

    def _match(self, image0: np.ndarray, image1: np.ndarray) -> Matches:
        return self._match_reporting(image0, image1, lambda fraction, stage: None)

    def _match_reporting(self, image0: np.ndarray, image1: np.ndarray, progress: Progress):
        """Dense warp of the two copies, sampled matches, both mapped to original pixels;
        the A->B warp and its certainty resampled to image 0's pixel grid."""
        copies = [
            resize_longest_edge(np.ascontiguousarray(as_rgb(image)), self.conf["resize_max"]).image
            for image in (image0, image1)
        ]
        tensors = [
            torch.from_numpy(c.astype(np.float32) / 255).permute(2, 0, 1).to(self.device)
            for c in copies
        ]
        with (
            torch.inference_mode(),
            autocast(self.device, self.conf["amp"], self.conf["bf16"]),
        ):
            out = self.network(*tensors, lambda f, stage: progress(0.95 * f, stage))
        progress(0.95, "sampling matches")
        # Sampled on the CPU, so a seed draws the same matches whatever the device.
        warp, certainty = out["warp"].float().cpu(), out["certainty"].float().cpu()
        seed = self.conf["seed"]
        generator = None if seed is None else torch.Generator().manual_seed(int(seed))
        index = threshold_balanced(
            warp, certainty, self.conf["num_samples"], self.conf["sample_threshold"], generator
        )
        picked = warp.reshape(-1, 4)[index].numpy()
        confidence = certainty.reshape(-1)[index].numpy()
        # The official filter: certainty > 0 and, in pixel-corner units of each copy,
        # x <= w - 1 and y <= h - 1.
        keep = confidence > 0
        for coords, copy in ((picked[:, :2], copies[0]), (picked[:, 2:], copies[1])):
            size = np.array([copy.shape[1], copy.shape[0]])
            keep &= (size / 2 * (coords + 1) <= size - 1).all(axis=1)
        shapes = [image.shape[:2] for image in (image0, image1)]
        dense_warp, dense_certainty = self._dense(warp, certainty, shapes)
        progress(1.0, "done")
        return Matches(
            to_original_pixels(picked[keep, :2], shapes[0][1], shapes[0][0]),
            to_original_pixels(picked[keep, 2:], shapes[1][1], shapes[1][0]),
            confidence[keep],
            dense_warp,
            dense_certainty,
        )

    @staticmethod
    def _dense(warp: torch.Tensor, certainty: torch.Tensor, shapes):
        """The A->B half resampled (bilinear, pixel centres) to image 0's (H0, W0) grid:
        warp (H0, W0, 2) in image-1 pixels and certainty (H0, W0)."""
        (h0, w0), (h1, w1) = shapes
        side = warp.shape[0]
        half = torch.cat([warp[:, :side, 2:].permute(2, 0, 1), certainty[None, :, :side]])
        half = F.interpolate(half[None].float(), (h0, w0), mode="bilinear", align_corners=False)
        flow = to_original_pixels(half[0, :2].permute(1, 2, 0).numpy(), w1, h1)
        return flow, half[0, 2].numpy()
