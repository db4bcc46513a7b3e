"""Where each downloadable checkpoint is published, and the name it gets in the cache folder
(one of the names ``weights.WeightsSpec`` looks up, so the loaders find it)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

# File names inside the Hugging Face repositories. Both vismatch mirrors and the transformers
# release publish one safetensors file; the names are written here only.
MIRROR_FILENAME = "model.safetensors"
TRANSFORMERS_FILENAME = "model.safetensors"
DINOV2_URL = "https://dl.fbaipublicfiles.com/dinov2/dinov2_vitl14/dinov2_vitl14_pretrain.pth"


@dataclass(frozen=True)
class WeightFile:
    """One downloadable file.

    Attributes:
        name: its name on the command line (``matchanything weights download NAME``).
        matcher: the registry entry that uses it.
        official: the file name the loader looks for (``WeightsSpec.filename``).
        target: its name in the cache folder once downloaded.
        check: loads a path strictly into the model; raises ``WeightsError`` if it does not fit.
        repo_id, filename, revision: its place on the Hugging Face hub, or
        url: a plain HTTP(S) address.
        size: its size in bytes where known (approximate), for listings.
        note: one line on what it is.
    """

    name: str
    matcher: str
    official: str
    target: str
    check: Callable[[Path], None]
    note: str
    repo_id: str | None = None
    filename: str | None = None
    revision: str = "main"
    url: str | None = None
    size: int | None = None

    @property
    def source(self) -> str:
        """Where it comes from, in words."""
        if self.repo_id:
            return f"huggingface.co/{self.repo_id} ({self.filename})"
        return str(self.url)


def _check_eloftr(path: Path) -> None:
    from .eloftr.matcher import check_weights

    check_weights(path)


def _check_roma(path: Path) -> None:
    from .roma.matcher import check_checkpoint

    check_checkpoint(path)


def _check_dinov2(path: Path) -> None:
    from .roma.matcher import check_dinov2

    check_dinov2(path)


SOURCES: tuple[WeightFile, ...] = (
    WeightFile(
        name="eloftr",
        matcher="matchanything-eloftr",
        official="matchanything_eloftr.ckpt",
        target="matchanything_eloftr.safetensors",
        check=_check_eloftr,
        note="MatchAnything-ELoFTR, the official weights as a state dict (vismatch mirror)",
        repo_id="vismatch/matchanything-eloftr",
        filename=MIRROR_FILENAME,
        size=64_000_000,
    ),
    WeightFile(
        name="eloftr-transformers",
        matcher="matchanything-eloftr",
        official="matchanything_eloftr.ckpt",
        target="matchanything_eloftr_transformers.safetensors",
        check=_check_eloftr,
        note="MatchAnything-ELoFTR, the transformers release (EfficientLoFTR names)",
        repo_id="zju-community/matchanything_eloftr",
        filename=TRANSFORMERS_FILENAME,
        size=64_300_000,
    ),
    WeightFile(
        name="roma",
        matcher="matchanything-roma",
        official="matchanything_roma.ckpt",
        target="matchanything_roma.safetensors",
        check=_check_roma,
        note="MatchAnything-ROMA without its backbone (vismatch mirror)",
        repo_id="vismatch/matchanything-roma",
        filename=MIRROR_FILENAME,
        size=445_502_400,
    ),
    WeightFile(
        name="dinov2",
        matcher="matchanything-roma",
        official="dinov2_vitl14_pretrain.pth",
        target="dinov2_vitl14_pretrain.pth",
        check=_check_dinov2,
        note="Meta's DINOv2 ViT-L/14, the backbone MatchAnything-ROMA needs",
        url=DINOV2_URL,
        size=1_200_000_000,
    ),
)


def get_source(name: str) -> WeightFile:
    for entry in SOURCES:
        if entry.name == name:
            return entry
    raise ValueError(f"unknown weights {name!r}; choose from {', '.join(e.name for e in SOURCES)}")


def sources_for(matcher: str) -> tuple[WeightFile, ...]:
    """The downloads that serve ``matcher``; the first per official file is the default."""
    return tuple(entry for entry in SOURCES if entry.matcher == matcher)
