"""Finding and loading checkpoints: never downloaded implicitly, always loaded safely and
strictly (``hub`` downloads them on request).

A checkpoint is found by explicit path, then an environment variable, then the
cache folder (``$MATCHANYTHING_CACHE`` or ``~/.cache/matchanything``). It is read
with ``torch.load(weights_only=True)`` or safetensors (a checkpoint is untrusted
input), unwrapped from a Lightning ``state_dict``, renamed by the model's own
function and loaded with ``strict=True``; every failure is a ``WeightsError``
whose message says what to do.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch


class WeightsError(RuntimeError):
    """A checkpoint is missing, unreadable or does not fit the model; the message says why."""


def cache_folder() -> Path:
    """``$MATCHANYTHING_CACHE`` or ``~/.cache/matchanything``: where checkpoints are looked up
    last and where downloads go."""
    return Path(os.environ.get("MATCHANYTHING_CACHE") or Path.home() / ".cache" / "matchanything")


@dataclass(frozen=True)
class WeightsSpec:
    """Where a model's checkpoint comes from.

    Attributes:
        filename: the official file name, looked up in the cache folder.
        env_var: environment variable that may hold a path to it.
        published: where users can get it (printed when it is missing).
        alternatives: other names looked up in the cache folder after ``filename`` (the
            files ``matchanything weights download`` writes from other sources).
    """

    filename: str
    env_var: str
    published: str
    alternatives: tuple[str, ...] = ()

    def cache_path(self, name: str | None = None) -> Path:
        """Where the cache folder keeps ``name`` (default: the official file name)."""
        return cache_folder() / (name or self.filename)

    def locate(self, explicit: str | Path | None = None) -> Path:
        """The checkpoint path (explicit, environment, cache), or a WeightsError saying
        which file to put where."""
        if explicit:
            path = Path(explicit).expanduser()
            if not path.is_file():
                raise WeightsError(f"checkpoint {path} does not exist.")
            return path
        from_env = os.environ.get(self.env_var)
        if from_env:
            path = Path(from_env).expanduser()
            if not path.is_file():
                raise WeightsError(f"${self.env_var} points to {path}, which does not exist.")
            return path
        for name in (self.filename, *self.alternatives):
            if self.cache_path(name).is_file():
                return self.cache_path(name)
        path = self.cache_path()
        raise WeightsError(
            f"{self.filename} not found. Get it from {self.published}, then either put it at "
            f"{path}, set ${self.env_var} to its path, or pass its path explicitly."
        )

    def available(self) -> bool:
        return _locates(self)


def _locates(weights: WeightsSpec | WeightsBundle) -> bool:
    """Whether every file of ``weights`` is where ``locate`` looks."""
    try:
        weights.locate()
    except WeightsError:
        return False
    return True


@dataclass(frozen=True)
class WeightsBundle:
    """The files of a model that needs several (a checkpoint and a backbone); each is
    found on its own and a missing one is named separately in the error.

    Attributes:
        model: the model's display name, for messages.
        specs: one ``WeightsSpec`` per file.
    """

    model: str
    specs: tuple[WeightsSpec, ...]

    def locate(self, explicit: Sequence[str | Path | None] | None = None) -> tuple[Path, ...]:
        """One path per spec (explicit paths in spec order, then environment, cache), or a
        WeightsError listing every missing file with where to put it."""
        explicit = explicit or [None] * len(self.specs)
        found, missing = [], []
        for spec, path in zip(self.specs, explicit, strict=True):
            try:
                found.append(spec.locate(path))
            except WeightsError as error:
                missing.append(str(error))
        if missing:
            names = " and ".join(spec.filename for spec in self.specs)
            listed = " ".join(f"({i}) {text}" for i, text in enumerate(missing, 1))
            raise WeightsError(f"{self.model} needs {names}; missing: {listed}")
        return tuple(found)

    def available(self) -> bool:
        return _locates(self)


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """Tensors of a checkpoint file: a plain or Lightning (``state_dict``) torch file,
    or safetensors. Pickled Python objects other than tensors are refused."""
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        try:
            return load_file(str(path))
        except (SafetensorError, OSError) as error:
            raise WeightsError(
                f"{path.name}: not a readable safetensors file ({error})."
            ) from error
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        raise WeightsError(
            f"{path.name} holds pickled Python objects besides tensors, which are not loaded "
            f"because unpickling can run code. If you trust its source, convert it once with "
            f"`matchanything convert-checkpoint {path} OUT.safetensors --trust-pickle`."
        ) from error
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as error:
        raise WeightsError(f"{path.name}: truncated or not a checkpoint ({error}).") from error
    if isinstance(payload, Mapping) and isinstance(payload.get("state_dict"), Mapping):
        payload = payload["state_dict"]
    if not isinstance(payload, Mapping) or not all(
        isinstance(v, torch.Tensor) for v in payload.values()
    ):
        raise WeightsError(f"{path.name}: expected a state dict of tensors.")
    return dict(payload)


def load_strict(
    module: torch.nn.Module,
    state_dict: Mapping[str, torch.Tensor],
    rename: Callable[[str], str],
    source: str,
    assign: bool = False,
) -> None:
    """Rename every key, cast to the module's dtypes and load with strict=True; a
    mismatch lists the missing, unexpected and wrongly shaped keys. ``assign`` adopts the
    tensors instead of copying them (for a module built on the meta device)."""
    renamed = {rename(key): value for key, value in state_dict.items()}
    expected = module.state_dict()
    missing = sorted(set(expected) - set(renamed))
    unexpected = sorted(set(renamed) - set(expected))
    wrong_shape = sorted(
        f"{k} {tuple(renamed[k].shape)} != {tuple(expected[k].shape)}"
        for k in set(expected) & set(renamed)
        if renamed[k].shape != expected[k].shape
    )
    if missing or unexpected or wrong_shape:

        def some(items):
            return ", ".join(items[:5]) + (f" and {len(items) - 5} more" if len(items) > 5 else "")

        problems = [
            f"{len(missing)} missing ({some(missing)})" if missing else "",
            f"{len(unexpected)} unexpected ({some(unexpected)})" if unexpected else "",
            f"{len(wrong_shape)} of another shape ({some(wrong_shape)})" if wrong_shape else "",
        ]
        raise WeightsError(
            f"{source} does not fit {type(module).__name__}: "
            + "; ".join(p for p in problems if p)
            + ". Is it the right checkpoint for this model?"
        )
    module.load_state_dict(
        {k: v.to(expected[k].dtype) for k, v in renamed.items()}, strict=True, assign=assign
    )


def convert_checkpoint(source: Path, target: Path, trust_pickle: bool = False) -> int:
    """Write the tensors of ``source`` (any layout ``read_state_dict`` accepts, or with
    ``trust_pickle`` a checkpoint holding other Python objects) to a safetensors file."""
    from safetensors.torch import save_file

    if trust_pickle:
        payload = torch.load(source, map_location="cpu", weights_only=False)  # the user vouched
        tensors = payload.get("state_dict", payload) if isinstance(payload, Mapping) else payload
        if not isinstance(tensors, Mapping):
            raise WeightsError(f"{source.name}: no state dict inside.")
        tensors = {k: v for k, v in tensors.items() if isinstance(v, torch.Tensor)}
    else:
        tensors = read_state_dict(source)
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(target))
    return len(tensors)
