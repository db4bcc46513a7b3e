"""Files a user takes away from a matched pair: matches (CSV, JSON), the transform
(JSON) and the rendered images (PNG), all in original-image pixels."""

from __future__ import annotations

import csv
import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image

from . import render
from .imageio import LoadedImage
from .pipeline import PairOutcome, reliability_warning
from .prepare import as_rgb
from .types import CONVENTION
from .views import render_inliers, render_matches

FUSION_EXPORTS = {
    "blend": {"alpha": 0.5},
    "checkerboard": {"tile": 64},
    "difference": {},
    "false_colour": {},
    "edges": {},
}


def _image_info(image: LoadedImage) -> dict:
    return {
        "name": image.name,
        "width": image.width,
        "height": image.height,
        "format": image.format,
        "dtype": str(image.original.dtype),
        "sha256": image.sha256,
    }


def matches_csv(outcome: PairOutcome) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["x0", "y0", "x1", "y1", "confidence", "inlier"])
    inliers = _inliers(outcome)
    m = outcome.matches
    for (x0, y0), (x1, y1), c, inlier in zip(m.kpts0, m.kpts1, m.confidence, inliers, strict=True):
        writer.writerow(
            [f"{x0:.3f}", f"{y0:.3f}", f"{x1:.3f}", f"{y1:.3f}", f"{c:.5f}", int(inlier)]
        )
    return buffer.getvalue()


def _inliers(outcome: PairOutcome) -> np.ndarray:
    geometry = outcome.geometry
    return geometry.inliers if geometry.success else np.zeros(len(outcome.matches), bool)


def matches_json(outcome: PairOutcome) -> dict:
    m = outcome.matches
    return {
        "convention": CONVENTION,
        "matcher": outcome.matcher,
        "image0": _image_info(outcome.image0),
        "image1": _image_info(outcome.image1),
        "num_matches": len(m),
        "kpts0": np.round(m.kpts0.astype(np.float64), 3).tolist(),
        "kpts1": np.round(m.kpts1.astype(np.float64), 3).tolist(),
        "confidence": np.round(m.confidence.astype(np.float64), 5).tolist(),
        "inlier": _inliers(outcome).astype(int).tolist(),
    }


def transform_json(outcome: PairOutcome) -> dict:
    geometry, options = outcome.geometry, outcome.options
    meaning = {
        "fundamental": "x1^T F x0 = 0 with x in homogeneous pixels",
        "essential": "x1^T E x0 = 0 with x = K^-1 [u, v, 1] normalised coordinates",
    }.get(geometry.model, "maps image-0 pixels to image-1 pixels: [x1, y1, 1] ~ M [x0, y0, 1]")
    return {
        "convention": CONVENTION,
        "model": geometry.model,
        "matrix": None if geometry.matrix is None else geometry.matrix.tolist(),
        "meaning": meaning,
        "success": geometry.success,
        "reason": geometry.reason,
        "num_matches": len(outcome.matches),
        "num_inliers": geometry.num_inliers,
        "chance_inliers": outcome.chance_inliers if geometry.success else None,
        "warning": reliability_warning(outcome),
        "estimator": {
            "method": options.method,
            "threshold_px": options.threshold,
            "confidence": options.confidence,
            "max_iters": options.max_iters,
        },
        "image0": {"width": outcome.image0.width, "height": outcome.image0.height},
        "image1": {"width": outcome.image1.width, "height": outcome.image1.height},
        "prealignment": None if outcome.prealignment is None else prealignment_json(outcome),
    }


def prealignment_json(outcome: PairOutcome) -> dict:
    """The global pre-alignment's hypotheses, the matchings tried and the choice."""
    found = outcome.prealignment
    return {
        "note": found.note(),
        "global_only": found.global_only,
        "chosen": found.chosen,
        "seconds": round(found.seconds, 4),
        "hypotheses": [
            {
                "matrix": h.matrix.tolist(),
                "score": h.score,
                "angle_deg": h.angle_deg,
                "scale": h.scale,
            }
            for h in found.hypotheses
        ],
        "candidates": [
            {
                "label": c.label,
                "inliers": c.geometry.num_inliers,
                "chance_inliers": c.chance_inliers,
                "agreement_px": c.agreement_px if math.isfinite(c.agreement_px) else None,
                "verified": c.verified,
                "rejection": c.rejection,
                "warp_score": c.warp_score,
                "reference_score": c.reference_score,
            }
            for c in found.candidates
        ],
    }


def rendered_images(outcome: PairOutcome) -> dict[str, np.ndarray]:
    """Every rendering of the pair by file stem; warps and overlays at image 1's full size."""
    full_height = max(outcome.image0.height, outcome.image1.height)
    images = {
        "matches": render_matches(outcome, max_height=full_height),
        "inliers": render_inliers(outcome, max_height=full_height),
    }
    images.update(outcome.warped_views)
    if "warped" in images:
        image1 = as_rgb(outcome.image1.rgb)
        for mode, params in FUSION_EXPORTS.items():
            images[f"fusion_{mode}"] = render.fuse(mode, images["warped"], image1, **params)
    return images


def png_bytes(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return buffer.getvalue()


def export_files(outcome: PairOutcome) -> dict[str, bytes]:
    """All exports of a pair by file name."""
    files = {
        "matches.csv": matches_csv(outcome).encode(),
        "matches.json": json.dumps(matches_json(outcome)).encode(),
        "transform.json": json.dumps(transform_json(outcome), indent=2).encode(),
        # replayable: `matchanything match --settings settings.json IMG0 IMG1`
        "settings.json": json.dumps(outcome.settings.to_dict(), indent=2).encode(),
    }
    files.update(
        {f"{stem}.png": png_bytes(image) for stem, image in rendered_images(outcome).items()}
    )
    return files


def write_exports(outcome: PairOutcome, folder: Path) -> list[Path]:
    """Write every export into ``folder`` (created); returns the paths written.

    Each file is written to a temporary name and renamed, so an interrupted run never
    leaves a half-written file under the final name.
    """
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, data in export_files(outcome).items():
        target = folder / name
        partial = folder / f".{name}.partial"
        partial.write_bytes(data)
        partial.replace(target)
        written.append(target)
    return written


def export_zip(outcome: PairOutcome) -> bytes:
    """Every export of the pair in one zip (matches, transform, settings, full-resolution
    images)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in export_files(outcome).items():
            archive.writestr(name, data)
    return buffer.getvalue()
