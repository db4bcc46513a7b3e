"""Where models run: the one resolution of a device name, the autocast of a run and the
release of GPU memory."""

from __future__ import annotations

import contextlib

import torch

DEVICES = ("auto", "cpu", "cuda", "mps")  # the names the CLI and the app offer


class DeviceError(ValueError):
    """A device that this machine does not have; the message is one line."""


def _mps_available() -> bool:
    backend = getattr(torch.backends, "mps", None)
    return bool(backend and backend.is_available())


def resolve_device(name: str | torch.device | None = "auto") -> torch.device:
    """``auto`` (or None): CUDA, else Apple's MPS, else the CPU; any other name
    (``cpu``, ``cuda``, ``cuda:1``, ``mps``) must exist here or a DeviceError says so."""
    text = str(name or "auto")
    if text == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        return torch.device("mps" if _mps_available() else "cpu")
    try:
        device = torch.device(text)
    except RuntimeError:
        raise DeviceError(f"unknown device {text!r}; choose one of {', '.join(DEVICES)}") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError(
                "--device cuda: this torch build or machine has no CUDA GPU "
                f"(torch {torch.__version__}); use --device cpu or auto"
            )
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise DeviceError(f"{text}: only {torch.cuda.device_count()} CUDA device(s) here")
    elif device.type == "mps" and not _mps_available():
        raise DeviceError("--device mps: Apple's MPS backend is not available; use cpu or auto")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise DeviceError(f"unknown device {text!r}; choose one of {', '.join(DEVICES)}")
    return device


def autocast(device: torch.device, amp: bool, bf16: bool = False):
    """The precision context of a forward pass: bfloat16 when asked (on any device), else
    float16 on CUDA when ``amp`` (as the official MatchAnything code runs on a GPU), else
    full float32."""
    if bf16:
        return torch.autocast(device.type, torch.bfloat16)
    if amp and device.type == "cuda":
        return torch.autocast("cuda", torch.float16)
    return contextlib.nullcontext()


def release_memory(devices) -> None:
    """Hand cached GPU memory back once models on ``devices`` were dropped."""
    if any(torch.device(d).type == "cuda" for d in devices) and torch.cuda.is_available():
        torch.cuda.empty_cache()
