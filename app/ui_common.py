"""Pieces the tabs of the app share: error messages and where they go, labels, common
widgets, viewer links, clean-up."""

from __future__ import annotations

import functools
import inspect
import logging
from collections.abc import Callable

import gradio as gr

from matchers.imageio import ImageLoadError
from matchers.reconstruction import DEFAULT_FOV_DEG
from matchers.registry import REGISTRY
from matchers.settings import DEFAULT_PREALIGN
from matchers.weights import WeightsError

log = logging.getLogger(__name__)


def error_message(error: Exception, handler: str) -> str:
    """What the page says about a failure, with what to try next."""
    if isinstance(error, gr.Error):
        return error.message
    if isinstance(error, ImageLoadError):
        return f"{error} Try another file, or pick an example."
    if isinstance(error, WeightsError):
        return (
            f"{error} Meanwhile pick another matcher: ELoFTR-tiny (the default) and the "
            "classical ones need no download."
        )
    if isinstance(error, MemoryError):
        return "Out of memory: lower the matching resolution or use smaller images."
    if isinstance(error, ValueError):
        return str(error)
    log.exception("handler %s failed", handler)
    return (
        f"Unexpected error ({type(error).__name__}: {error}); details are in the server "
        "log. Try again, or another matcher or pair."
    )


def user_errors(handler):
    """Turn every failure into a readable message in the UI; the server keeps serving."""

    @functools.wraps(handler)
    def wrapper(*args, **kwargs):
        try:
            return handler(*args, **kwargs)
        except Exception as error:  # noqa: BLE001 - any bug must still leave a message, not a dead UI
            raise gr.Error(error_message(error, handler.__name__)) from error

    return wrapper


def from_page(request: gr.Request | None) -> bool:
    """Whether a request comes from the app's page (``gradio_client`` marks its calls as
    API calls with the ``x-gradio-user: api`` header)."""
    return request is not None and request.headers.get("x-gradio-user") != "api"


def session_key(request: gr.Request | None) -> str:
    """The browser session a request belongs to ("" for direct Python calls)."""
    return (request.session_hash if request is not None else None) or ""


def reports_errors(failed: Callable[[str], tuple]):
    """For a handler with a ``request: gr.Request`` parameter: a failure in a request from
    the page returns ``failed("**Error:** message")``, its outputs with the message for the
    status box and no view left of an old result (so no error badge over it either); API
    and Python callers get a ``gr.Error``."""

    def decorate(handler):
        signature = inspect.signature(handler)

        @functools.wraps(handler)
        def wrapper(*args, **kwargs):
            try:
                return handler(*args, **kwargs)
            except Exception as error:  # noqa: BLE001 - any bug must still leave a message
                message = error_message(error, handler.__name__)
                request = signature.bind_partial(*args, **kwargs).arguments.get("request")
                if from_page(request):
                    return failed(f"**Error:** {message}")
                raise gr.Error(message) from error

        return wrapper

    return decorate


def matcher_label(info) -> str:
    missing = info.needs_weights and info.missing_weights()
    return f"{info.display_name} ({info.kind}{', weights missing' if missing else ''})"


def matcher_choices() -> list[tuple[str, str]]:
    """Every registered matcher as a dropdown choice; a label says when weights are missing
    (the page's stylesheet greys those out)."""
    return [(matcher_label(info), name) for name, info in REGISTRY.items()]


def fov_slider(label: str) -> gr.Slider:
    return gr.Slider(20, 120, value=DEFAULT_FOV_DEG, step=1, label=label)


# The events that run a matcher (Match, Suggest, Evaluate) share the server's --concurrency
# slots: at most that many matchings at once, whatever the tab.
MATCHING = {"concurrency_id": "matching", "concurrency_limit": "default"}

PREALIGN_CHOICES = [
    ("Global alignment, then matching", "global"),
    ("None", "none"),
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
