"""What the app shows for a matched pair: display-sized renderings and text.

No gradio here: the UI module wires these to widgets, the tests call them directly.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np

from . import pipeline, render
from .export import export_files
from .pipeline import PairOutcome
from .resize import resize_longest_edge

DISPLAY_MAX_EDGE = 1280  # longest edge of warps and overlays in the browser
MATCHES_MAX_HEIGHT = 720


def for_display(image: np.ndarray | None) -> np.ndarray | None:
    return None if image is None else resize_longest_edge(image, DISPLAY_MAX_EDGE).image


def matches_view(outcome: PairOutcome, inliers_only: bool) -> np.ndarray:
    return pipeline.render_matches(outcome, inliers_only, max_height=MATCHES_MAX_HEIGHT)


def warped_view(outcome: PairOutcome) -> np.ndarray | None:
    """Image 0 warped onto image 1, or both rectified side by side (F)."""
    views = outcome.warped_views
    if "warped" in views:
        return for_display(views["warped"])
    if "rectified0" in views:
        canvas, _, _ = render.side_by_side(views["rectified0"], views["rectified1"])
        return for_display(canvas)
    return None


def fusion_view(outcome: PairOutcome, mode: str, alpha: float, tile: int) -> np.ndarray | None:
    params = {"blend": {"alpha": alpha}, "checkerboard": {"tile": int(tile)}}.get(mode, {})
    return for_display(pipeline.fusion(outcome, mode, **params))


def certainty_view(outcome: PairOutcome) -> np.ndarray | None:
    """A dense matcher's certainty over image 0 with its colour bar; None for others."""
    certainty = outcome.matches.certainty
    if certainty is None:
        return None
    overlay = for_display(render.certainty_overlay(outcome.image0.rgb, certainty))
    return render.with_legend(overlay, render.legend_colorbar(overlay.shape[1], "certainty"))


def slow_warning(info, matchings: int = 1) -> str | None:
    """The warning shown before a run of a matcher that is slow on a CPU, else None;
    ``matchings``: how many times the run matches the pair (4 with the rotation search)."""
    if not info.cpu_seconds:
        return None
    times = f", {matchings} times here" if matchings > 1 else ""
    return (
        f"{info.display_name} takes about {info.cpu_seconds:.0f} s per pair on a CPU "
        f"(measured with 2 threads){times}; progress is shown while it runs."
    )


def matcher_note(info) -> str:
    """What the UI says under the matcher choice: missing weights, else the description
    and, for slow matchers, their CPU cost."""
    missing = info.missing_weights()
    if missing:
        return f"⚠ {missing}"
    slow = slow_warning(info)
    return info.description + (f"\n\n⏱ {slow}" if slow else "")


def info_markdown(outcome: PairOutcome) -> str:
    """Counts, timings and the fit's outcome, for the results panel."""
    geometry, image0, image1 = outcome.geometry, outcome.image0, outcome.image1
    lines = [
        f"**{len(outcome.matches)} matches** with `{outcome.matcher}` in "
        f"{outcome.match_seconds:.2f} s",
        f"image 0: {image0.name} ({image0.width}×{image0.height}, {image0.original.dtype}) · "
        f"image 1: {image1.name} ({image1.width}×{image1.height}, {image1.original.dtype})",
    ]
    if outcome.turn:
        lines.append(f"Rotation search: {pipeline.turn_note(outcome.turn)}")
    if geometry.success:
        lines.append(
            f"**{geometry.num_inliers} inliers** of the {geometry.model} fit "
            f"({outcome.options.method}, {outcome.options.threshold:g} px) in "
            f"{outcome.estimate_seconds * 1000:.0f} ms"
        )
        warning = pipeline.reliability_warning(outcome)
        if warning:
            lines.append(f"⚠ {warning}")
    else:
        lines.append(f"**No {geometry.model}**: {geometry.reason}")
    if outcome.nonrigid:
        lines.append(nonrigid_line(outcome))
    return "\n\n".join(lines)


def nonrigid_line(outcome: PairOutcome) -> str:
    registration = outcome.registration
    if registration is None:
        return "Non-rigid warp: needs a successful affine fit."
    if registration.forward is None:
        return f"Non-rigid warp: {registration.reason}; the warp stays affine."
    return f"Non-rigid warp: B-spline fitted to {registration.matches_used} matches."


def export_zip(outcome: PairOutcome) -> bytes:
    """Every export of the pair in one zip (matches, transform, full-resolution images)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in export_files(outcome).items():
            archive.writestr(name, data)
    return buffer.getvalue()
