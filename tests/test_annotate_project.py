"""Projects: uploads kept safely, sample imports, exports that read back, and a
project's landmarks scored by the same evaluator as the published data set."""

from pathlib import Path

import numpy as np
import pytest
from helpers import write_pair

from annotate import project
from annotate.evaluate import project_dataset
from annotate.store import LandmarkStore, StoreError
from evaluation import formats
from evaluation.datasets import load_birl
from evaluation.runner import dataset_settings, evaluate
from matchers.registry import create_matcher


@pytest.fixture
def store(tmp_path):
    with LandmarkStore(tmp_path / "gt.sqlite") as store:
        yield store


def test_uploads_are_copied_by_content_and_survive_the_original(store, tmp_path):
    path0, path1, _ = write_pair(tmp_path)
    image0 = project.import_image(store, path0, keep_copy=True)
    assert project.import_image(store, path0, keep_copy=True) == image0  # same content, same id
    path0.unlink()  # the browser's temporary file goes away ...
    kept = project.image_path(store, image0)  # ... the project's copy stays
    assert kept.parent == project.images_folder(store) and kept.is_file()
    assert store.image_record(image0).width == 640
    bad = tmp_path / "notes.png"
    bad.write_text("not an image")
    with pytest.raises(ValueError, match="notes.png"):
        project.import_image(store, bad, keep_copy=True)
    assert not list(project.images_folder(store).glob("*.tmp*"))


def test_every_export_format_reads_back(store, tmp_path):
    path0, path1, H = write_pair(tmp_path)
    pair = store.add_pair(
        "demo", "a->b", project.import_image(store, path0), project.import_image(store, path1)
    )
    points0 = np.array([[10.25, 20.5], [300.0, 200.0], [600.5, 50.0]])
    points1 = points0 + [3.0, -1.5]
    for p0, p1 in zip(points0, points1, strict=True):
        store.add(pair, *p0, *p1, "ann")
    out = tmp_path / "out"
    source, target, table = project.export_pair(store, pair, out, "anhir")
    np.testing.assert_array_equal(formats.read_anhir(source), points0)
    np.testing.assert_array_equal(formats.read_anhir(target), points1)
    (exported,) = load_birl(table).pairs  # the pair table is the one ANHIR tools read
    np.testing.assert_array_equal(exported.points1, points1)
    assert exported.path0 == path0.resolve() and exported.diagonal1 == pytest.approx(800.0)
    (bigwarp,) = project.export_pair(store, pair, out, "bigwarp")
    np.testing.assert_array_equal(
        np.hstack(formats.read_bigwarp(bigwarp)), np.hstack([points0, points1])
    )
    (corrs,) = project.export_pair(store, pair, out, "corrs")
    np.testing.assert_array_equal(
        np.hstack(formats.read_corrs(corrs)), np.hstack([points0, points1])
    )
    (record,) = project.export_pair(store, pair, out, "json")
    record = formats.read_json(record)
    assert record["image1"]["width"] == 640 and record["landmarks"][0]["annotator"] == "ann"
    np.testing.assert_array_equal(record["points0"], points0)
    with pytest.raises(StoreError, match="unknown export format"):
        project.export_pair(store, pair, out, "xlsx")


@pytest.mark.data
def test_samples_import_once_and_score_as_the_published_evaluator(store, data_dir):
    counts = project.import_samples(store, data_dir)
    assert counts == {"birl": 2, "wxbs": 4}
    assert project.import_samples(store, data_dir) == counts  # importing again adds nothing
    birl = store.pairs("birl")
    assert [len(store.landmarks(p.id)) for p in birl] == [69, 78]
    assert birl[0].diagonal1 == pytest.approx(1405.1)  # the table's value, kept for rTRE
    sift = create_matcher("sift")
    table = data_dir / "histology/birl/data-images/pairs-imgs-lnds_histol.csv"
    birl, project_birl = load_birl(table), project_dataset(store, "birl")
    published = evaluate(sift, dataset_settings("sift", birl), birl)
    ours = evaluate(sift, dataset_settings("sift", project_birl), project_birl)
    assert [r.pair for r in ours] == [r.pair for r in published]
    for a, b in zip(ours, published, strict=True):
        assert a.rtre == b.rtre and a.rtre_nonrigid == b.rtre_nonrigid and a.error == b.error
    wxbs = project_dataset(store, "wxbs", "fundamental")
    assert wxbs.protocol == "epipolar" and len(wxbs.pairs) == 4


def test_a_project_without_landmarks_cannot_be_scored(store, tmp_path):
    path0, path1, _ = write_pair(tmp_path)
    store.add_pair(
        "empty", "a-b", project.import_image(store, path0), project.import_image(store, path1)
    )
    with pytest.raises(StoreError, match="no pair with landmarks"):
        project_dataset(store, "empty")
    with pytest.raises(StoreError, match="not one of"):
        project_dataset(store, "empty", "essential")


@pytest.mark.data
def test_cli_imports_exports_and_evaluates_a_project(tmp_path, data_dir, capsys):
    from app.cli import main

    db = str(tmp_path / "gt.sqlite")
    assert main(["project", "--db", db, "import-samples", str(data_dir)]) == 0
    assert (
        main(
            [
                "project",
                "--db",
                db,
                "export",
                "wxbs",
                "--format",
                "corrs",
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 0
    )
    assert len(list(Path(tmp_path / "x").glob("*_corrs.txt"))) == 4
    out = tmp_path / "eval"
    assert main(["eval", "--project", "birl", "--db", db, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "project/birl" in printed and "non-rigid" in printed
    assert (out / "summary.csv").read_text().count("project/birl") == 1
    assert main(["eval", "--project", "birl", "--db", str(tmp_path / "none.sqlite")]) == 2
