"""Projects on disk: image files, imports of published ground truth, exports.

Uploaded images are kept as content-addressed copies in a folder beside the database
(``<database stem>-images/``), so a landmark never loses its image when a browser's
temporary file goes away. Imported data sets are referenced where they lie.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from evaluation import formats
from evaluation.datasets import Dataset, load_birl, load_wxbs
from matchers.imageio import file_sha256, load_image

from .store import LandmarkStore, StoreError

EXPORT_FORMATS = ("anhir", "bigwarp", "corrs", "json")
ANHIR_COLUMNS = (
    "Target image",
    "Source image",
    "Target landmarks",
    "Source landmarks",
    "Image size [pixels]",
    "Image diagonal [pixels]",
)


def images_folder(store: LandmarkStore) -> Path:
    return store.path.with_name(store.path.stem + "-images")


def import_image(store: LandmarkStore, path: str | Path, keep_copy: bool = False) -> int:
    """The store's id of an image file (validated by decoding it); ``keep_copy`` stores
    a copy beside the database (for uploads), else the file is referenced in place."""
    path = Path(path)
    image = load_image(path)  # refuses what is not a readable image, with the reason
    height, width = image.rgb.shape[:2]
    digest = file_sha256(path)
    reference = path.resolve()
    if keep_copy:
        folder = images_folder(store)
        folder.mkdir(parents=True, exist_ok=True)
        reference = folder / f"{digest}{path.suffix.lower()}"
        if not reference.exists():
            with tempfile.NamedTemporaryFile(dir=folder, delete=False) as handle:
                shutil.copyfileobj(open(path, "rb"), handle)
            os.replace(handle.name, reference)  # atomic: never a half-written copy
    return store.image(digest, width, height, str(reference))


def image_path(store: LandmarkStore, image_id: int) -> Path:
    record = store.image_record(image_id)
    if not record.path or not Path(record.path).is_file():
        raise StoreError(f"the file of image {record.sha256[:12]} is missing ({record.path})")
    return Path(record.path)


def pair_points(store: LandmarkStore, pair_id: int) -> tuple[np.ndarray, np.ndarray]:
    """(points0, points1) of a pair's live landmarks, (N, 2) each."""
    marks = store.landmarks(pair_id)
    points = np.array([[m.x0, m.y0, m.x1, m.y1] for m in marks], np.float64).reshape(-1, 4)
    return points[:, :2], points[:, 2:]


def _add_points(store, pair_id, points0, points1, annotator) -> None:
    if store.landmarks(pair_id):
        return  # imported before: an import never duplicates or overwrites landmarks
    for (x0, y0), (x1, y1) in zip(points0, points1, strict=True):
        store.add(pair_id, float(x0), float(y0), float(x1), float(y1), annotator)


def import_dataset(store: LandmarkStore, project: str, dataset: Dataset, annotator: str):
    """The pairs of a landmark data set read by the evaluator's loaders (so a project
    holds exactly what the published evaluation scores), with their GT points; the
    project is then scored with the data set's model."""
    store.set_project_model(project, dataset.model)
    pair_ids = []
    for pair in dataset.pairs:
        pair_id = store.add_pair(
            project,
            pair.name.replace("/", "_"),
            import_image(store, pair.path0),
            import_image(store, pair.path1),
            pair.diagonal1,
        )
        _add_points(store, pair_id, pair.points0, pair.points1, annotator)
        pair_ids.append(pair_id)
    return pair_ids


def import_anhir_table(store: LandmarkStore, project: str, table: Path) -> list[int]:
    """An ANHIR pair table (source = image 0, target = image 1) with its landmarks (the
    first min(n0, n1) rows) and the table's diagonal."""
    return import_dataset(store, project, load_birl(table), f"import:{table.name}")


def import_wxbs(store: LandmarkStore, project: str, folder: Path) -> list[int]:
    """Every WxBS scene below ``folder`` (01.*, 02.*, corrs.txt) as a pair."""
    return import_dataset(store, project, load_wxbs(folder), "import:corrs.txt")


def import_samples(store: LandmarkStore, data_dir: Path) -> dict[str, int]:
    """The BIRL histology pairs and the WxBS scenes of the shared data as the sample
    projects "birl" and "wxbs"; the number of pairs of each."""
    birl = import_anhir_table(
        store, "birl", data_dir / "histology/birl/data-images/pairs-imgs-lnds_histol.csv"
    )
    wxbs = import_wxbs(store, "wxbs", data_dir / "multimodal/wxbs")
    return {"birl": len(birl), "wxbs": len(wxbs)}


def export_pair(store: LandmarkStore, pair_id: int, folder: Path, fmt: str) -> list[Path]:
    """Write one pair's landmarks in ``fmt`` (one of EXPORT_FORMATS); the files written."""
    pair = store.pair(pair_id)
    points0, points1 = pair_points(store, pair_id)
    folder.mkdir(parents=True, exist_ok=True)
    stem = folder / pair.name.replace(">", "")
    if fmt == "anhir":
        return _export_anhir(store, pair, points0, points1, folder, stem)
    if fmt == "bigwarp":
        path = stem.with_name(stem.name + "_bigwarp.csv")
        formats.write_bigwarp(path, points0, points1)
    elif fmt == "corrs":
        path = stem.with_name(stem.name + "_corrs.txt")
        formats.write_corrs(path, points0, points1)
    elif fmt == "json":
        path = stem.with_name(stem.name + ".json")
        records = [store.image_record(i) for i in (pair.image0, pair.image1)]
        described = [
            {"sha256": r.sha256, "width": r.width, "height": r.height, "path": r.path}
            for r in records
        ]
        annotators = [m.annotator for m in store.landmarks(pair_id)]
        formats.write_json(path, pair.name, *described, points0, points1, annotators)
    else:
        raise StoreError(f"unknown export format {fmt!r}; choose one of {EXPORT_FORMATS}")
    return [path]


def _export_anhir(store, pair, points0, points1, folder, stem) -> list[Path]:
    """Source (image 0) and target (image 1) landmark CSVs and the ANHIR pair table."""
    source = stem.with_name(stem.name + "_source.csv")
    target = stem.with_name(stem.name + "_target.csv")
    formats.write_anhir(source, points0)
    formats.write_anhir(target, points1)
    image0, image1 = (store.image_record(i) for i in (pair.image0, pair.image1))
    diagonal = pair.diagonal1 or math.hypot(image1.width, image1.height)
    table = stem.with_name(stem.name + "_pairs.csv")
    with open(table, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(ANHIR_COLUMNS)
        writer.writerow(
            [
                image1.path,
                image0.path,
                target.name,
                source.name,
                f"({image1.height}, {image1.width})",
                f"{diagonal:.1f}",
            ]
        )
    return [source, target, table]
