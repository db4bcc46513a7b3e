"""Pieces the tabs of the app share: error handling, labels, common widgets, viewer links,
clean-up."""

from __future__ import annotations

import functools
import logging

import gradio as gr

from matchers.imageio import ImageLoadError
from matchers.reconstruction import DEFAULT_FOV_DEG
from matchers.settings import DEFAULT_PREALIGN
from matchers.weights import WeightsError

log = logging.getLogger(__name__)


def user_errors(handler):
    """Turn every failure into a readable message in the UI; the server keeps serving."""

    @functools.wraps(handler)
    def wrapper(*args, **kwargs):
        try:
            return handler(*args, **kwargs)
        except gr.Error:
            raise
        except (ImageLoadError, WeightsError, ValueError) as error:
            raise gr.Error(str(error)) from error
        except MemoryError as error:
            raise gr.Error(
                "Out of memory: lower the matching resolution or use smaller images."
            ) from error
        except Exception as error:  # noqa: BLE001 - any bug must still leave a message, not a dead UI
            log.exception("handler %s failed", handler.__name__)
            raise gr.Error(
                f"Unexpected error ({type(error).__name__}: {error}); "
                "details are in the server log."
            ) from error

    return wrapper


def matcher_label(info) -> str:
    missing = info.needs_weights and info.missing_weights()
    return f"{info.display_name} ({info.kind}{', weights missing' if missing else ''})"


def fov_slider(label: str) -> gr.Slider:
    return gr.Slider(20, 120, value=DEFAULT_FOV_DEG, step=1, label=label)


PREALIGN_CHOICES = [
    ("Global alignment, then matching", "global"),
    ("None", "none"),
    ("Quarter turns of image 0 (4x the time)", "quarter-turns"),
]


def prealign_radio(elem_id: str) -> gr.Radio:
    """How image 0 is brought near image 1 before matching (``MatchSettings.prealign``)."""
    return gr.Radio(
        PREALIGN_CHOICES, value=DEFAULT_PREALIGN, label="Pre-alignment", elem_id=elem_id
    )


def viewer_link(host: str, port: int, detail: str) -> str:
    """Markdown link to a viewer this app started, saying which machine serves it."""
    where = "this machine" if host in ("127.0.0.1", "localhost") else f"the app's host ({host})"
    shown = "127.0.0.1" if host == "0.0.0.0" else host
    return (
        f"**[Open the 3D view](http://{shown}:{port}/)** — {detail}; "
        f"viser on port {port} of {where}."
    )


def close_resource(resource) -> None:
    """State clean-up of a session's 3D viewer or tracks session."""
    if resource is not None:
        resource.close()
