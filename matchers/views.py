"""What is shown of a matched pair: the renderings (matches, inliers, fusion), their
display-sized versions and the summary text.

No gradio here: the UI wires these to widgets, the CLI and exports call the renderings,
the tests call them directly.
"""

from __future__ import annotations

import numpy as np

from . import pipeline, render
from .geometry import (
    PLANAR_MODELS,
    EstimatorOptions,
    Geometry,
    decompose_planar,
    fundamental_from_essential,
)
from .hub import lacking
from .pipeline import PairOutcome
from .prepare import as_rgb, resize_longest_edge

DISPLAY_MAX_EDGE = 1280  # longest edge of warps and overlays in the browser
MATCHES_MAX_HEIGHT = 720
MATCHES_DRAWN = 200  # lines the matches view draws at most (the data keeps every match)
EPIPOLAR_DRAWN = 20  # inlier matches the epipolar view draws with their lines
MIN_SCENE_POINTS = 20  # fewer triangulated points: no usable baseline for a 3D view
PLANAR_THRESHOLD = 2.0  # px: the homography test of a 3D view (twice its pose fit's: a
# point's distance counts both axes, an epipolar one only the one across the line)
PLANAR_SHARE = 0.9  # a homography explaining this share of the pose inliers: planar pair
THUMBNAIL_HEIGHT = 96  # of an example pair in the gallery


def for_display(image: np.ndarray | None) -> np.ndarray | None:
    return None if image is None else resize_longest_edge(image, DISPLAY_MAX_EDGE).image


def matches_view(outcome: PairOutcome, inliers_only: bool) -> np.ndarray:
    return render_matches(outcome, inliers_only, MATCHES_MAX_HEIGHT, MATCHES_DRAWN)


def pair_thumbnail(image0: np.ndarray, image1: np.ndarray) -> np.ndarray:
    """Both images side by side, small (the examples gallery)."""
    return render.side_by_side(image0, image1, THUMBNAIL_HEIGHT)[0]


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
    """The fusion overlay of a planar fit; the epipolar lines of an epipolar one (F, E:
    no single warp to fuse)."""
    if outcome.geometry.success and outcome.geometry.model not in PLANAR_MODELS:
        return epipolar_view(outcome)
    params = {"blend": {"alpha": alpha}, "checkerboard": {"tile": int(tile)}}.get(mode, {})
    return for_display(fusion(outcome, mode, **params))


def result_labels(outcome: PairOutcome | None) -> tuple[str, str]:
    """The titles of the fusion and warp panels for this outcome's model."""
    if outcome is not None and outcome.geometry.model not in PLANAR_MODELS:
        return (
            f"Epipolar lines of {EPIPOLAR_DRAWN} inlier matches",
            "Rectified pair (epipolar lines are rows)",
        )
    return "Fusion of warped image 0 and image 1", "Image 0 warped onto image 1"


def epipolar_view(outcome: PairOutcome) -> np.ndarray | None:
    """A fixed sample of inlier matches with their epipolar lines in both images."""
    geometry = outcome.geometry
    if not geometry.success or geometry.model in PLANAR_MODELS:
        return None
    F = geometry.matrix
    if geometry.model == "essential":
        F = fundamental_from_essential(F, outcome.K0, outcome.K1)
    inliers = outcome.matches.subset(geometry.inliers)
    drawn = inliers.subset(render.drawn_subset(len(inliers), EPIPOLAR_DRAWN))
    canvas = render.draw_epipolar(
        outcome.image0.rgb,
        outcome.image1.rgb,
        drawn.kpts0,
        drawn.kpts1,
        F,
        max_height=MATCHES_MAX_HEIGHT,
        text=f"{len(drawn)} of {len(inliers)} inliers with their epipolar lines",
    )
    return for_display(canvas)


def certainty_view(outcome: PairOutcome) -> np.ndarray | None:
    """A dense matcher's certainty over image 0 with its colour bar; None for others."""
    certainty = outcome.matches.certainty
    if certainty is None:
        return None
    overlay = for_display(render.certainty_overlay(outcome.image0.rgb, certainty))
    return render.with_legend(overlay, render.legend_colorbar(overlay.shape[1], "certainty"))


def baseline_problem(outcome: PairOutcome, scene_points: int, pose_inliers: int) -> str | None:
    """Why a two-view scene of ``scene_points`` (from ``pose_inliers`` of the essential
    fit) is no 3D view, or None: a homography explains the matches as well (a planar pair,
    or one taken from one spot), or too few points are seen under enough parallax."""
    matches = outcome.matches
    planar = EstimatorOptions("homography", "magsac", PLANAR_THRESHOLD).fit(
        matches.kpts0, matches.kpts1
    )
    if planar.num_inliers < PLANAR_SHARE * pose_inliers and scene_points >= MIN_SCENE_POINTS:
        return None
    return (
        f"No usable baseline: a homography explains {planar.num_inliers} of the "
        f"{len(matches)} matches ({pose_inliers} fit the relative pose, {scene_points} "
        "triangulate with enough parallax). The pair looks planar or taken from one spot; "
        "a 3D view needs photos of a 3D scene from two places"
    )


def slow_warning(info, matchings: int = 1) -> str | None:
    """The warning shown before a run of a matcher that is slow on a CPU, else None;
    ``matchings``: how many times the run may match the pair (several with the global
    pre-alignment)."""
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
    if info.missing_weights():
        files = " and ".join(
            f"{entry.official} ({entry.size / 1e6:.0f} MB)" if entry.size else entry.official
            for entry in lacking(info.name)
        )
        return (
            f"⚠ **Weights missing.** *Download weights* fetches {files}. To place them by "
            "hand, `matchanything weights status` says where they go."
        )
    slow = slow_warning(info)
    return info.description + (f"\n\n⏱ {slow}" if slow else "")


def info_markdown(outcome: PairOutcome) -> str:
    """Counts, timings, the fit's outcome and the transform, then the images and the
    pre-alignment's account, for the results panel."""
    geometry, image0, image1 = outcome.geometry, outcome.image0, outcome.image1
    lines = [
        f"**{len(outcome.matches)} matches** with `{outcome.matcher}` on {outcome.device} in "
        f"{outcome.match_seconds:.2f} s",
    ]
    if outcome.global_only and outcome.prealignment.confident:
        lines.append(
            "**Global alignment only, no local matches**: the warp and fusion show the "
            "similarity the global alignment found; no match supports it."
        )
    elif outcome.global_only:
        lines.append(
            "**Not registered with confidence**: the warp and fusion show the global "
            "alignment's best guess; no match supports it and it barely beats the runner-up."
        )
    elif geometry.success:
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
    if geometry.success:
        lines.append(transform_line(geometry))
    if outcome.nonrigid:
        lines.append(nonrigid_line(outcome))
    # the details last: the results panel may scroll them
    lines.append(
        f"image 0: {image0.name} ({image0.width}×{image0.height}, {image0.original.dtype}) · "
        f"image 1: {image1.name} ({image1.width}×{image1.height}, {image1.original.dtype})"
    )
    if outcome.prealignment:
        lines.append(f"Pre-alignment: {outcome.prealignment.note()}")
    return "\n\n".join(lines)


def transform_line(geometry: Geometry) -> str:
    """A successful fit in words: rotation, scales, shear and translation of a planar warp."""
    if geometry.model not in PLANAR_MODELS:
        return f"Transform: {geometry.model} matrix (epipolar geometry, no single warp)."
    parts = decompose_planar(geometry.matrix)
    tx, ty = parts.translation
    shear = round(parts.shear, 3) + 0.0  # no "-0.000"
    text = (
        f"Transform: rotation {parts.rotation_deg:.1f}°, scale {parts.scale_x:.3f} × "
        f"{parts.scale_y:.3f}, shear {shear:.3f}, translation ({tx:.1f}, {ty:.1f}) px"
    )
    if geometry.model == "homography":
        text += f", perspective ({parts.perspective[0]:.2g}, {parts.perspective[1]:.2g})"
    return text


def status_text(outcome: PairOutcome) -> str:
    """The status line after a match or re-fit: a warning with what to try, else what the
    controls do now."""
    geometry = outcome.geometry
    if outcome.global_only:
        guess = "" if outcome.prealignment.confident else " (a best guess, not confident)"
        return (
            f"⚠ No local matches support the global alignment shown{guess}. Try another "
            "matcher, a higher matching resolution or a lower match threshold, or place a "
            "few landmarks in the Annotate tab."
        )
    if not geometry.success:
        return (
            f"⚠ No {geometry.model}: {geometry.reason}. Try a higher inlier threshold, "
            "another model, or another matcher."
        )
    if pipeline.reliability_warning(outcome):
        global_align = "" if outcome.prealignment else ", the global pre-alignment,"
        return (
            f"⚠ The fit looks unreliable (see the summary). Try another matcher{global_align} "
            "or another model."
        )
    return (
        f"✓ {geometry.num_inliers} inliers of {len(outcome.matches)} matches. Changing the "
        "model, method or inlier threshold re-fits at once."
    )


def nonrigid_line(outcome: PairOutcome) -> str:
    registration = outcome.registration
    if registration is None:
        return "Non-rigid warp: needs a successful affine fit."
    if registration.forward is None:
        return f"Non-rigid warp: {registration.reason}; the warp stays affine."
    return f"Non-rigid warp: B-spline fitted to {registration.matches_used} matches."


def render_matches(
    outcome: PairOutcome,
    inliers_only: bool = False,
    max_height: int = 720,
    max_lines: int | None = None,
):
    """Matches coloured by confidence with a colour-bar legend, strongest drawn last; at
    most ``max_lines`` of them (a fixed random subset), the caption says how many."""
    matches = outcome.matches
    if inliers_only and outcome.geometry.success:
        matches = matches.subset(outcome.geometry.inliers)
    total = len(matches)
    kind = "inlier matches" if inliers_only else "matches"
    caption = f"{total} {kind}"
    drawn = render.drawn_subset(total, max_lines)
    if len(drawn) < total:
        matches = matches.subset(drawn)
        caption = f"showing {len(drawn)} of {total} {kind}"
    order = np.argsort(matches.confidence, kind="stable")
    canvas = render.draw_matches(
        outcome.image0.rgb,
        outcome.image1.rgb,
        matches.kpts0[order],
        matches.kpts1[order],
        render.confidence_colors(matches.confidence[order]),
        max_height=max_height,
        text=caption,
    )
    return render.with_legend(canvas, render.legend_colorbar(canvas.shape[1], "confidence"))


def render_inliers(outcome: PairOutcome, max_height: int = 720) -> np.ndarray:
    """Inliers green, outliers red, with a legend."""
    geometry = outcome.geometry
    inliers = geometry.inliers if geometry.success else np.zeros(len(outcome.matches), bool)
    order = np.argsort(inliers, kind="stable")  # outliers first, inliers on top
    canvas = render.draw_matches(
        outcome.image0.rgb,
        outcome.image1.rgb,
        outcome.matches.kpts0[order],
        outcome.matches.kpts1[order],
        render.inlier_colors(inliers[order]),
        max_height=max_height,
        text=f"{int(inliers.sum())} / {len(inliers)} inliers ({geometry.model})",
    )
    legend = render.legend_swatches(
        canvas.shape[1], [(render.INLIER_RGB, "inlier"), (render.OUTLIER_RGB, "outlier")]
    )
    return render.with_legend(canvas, legend)


def fusion(outcome: PairOutcome, mode: str, **params) -> np.ndarray | None:
    """A fusion overlay of warped image 0 and image 1 (planar models only)."""
    views = outcome.warped_views
    if "warped" not in views:
        return None
    return render.fuse(mode, views["warped"], as_rgb(outcome.image1.rgb), **params)
