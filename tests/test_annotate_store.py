"""The landmark store: edits and history, concurrent writers, a writer killed mid-edit,
and every format's round trip."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from annotate.store import MIGRATIONS, SCHEMA_VERSION, LandmarkStore, StoreError
from evaluation import formats

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def store(tmp_path):
    with LandmarkStore(tmp_path / "gt.sqlite") as store:
        yield store


def pair_in(store):
    image0 = store.image("a" * 64, 640, 480, "a.png")
    image1 = store.image("b" * 64, 800, 600, "b.png")
    return store.add_pair("demo", "a-b", image0, image1)


def coordinates(store, pair):
    return [(m.x0, m.y0, m.x1, m.y1) for m in store.landmarks(pair)]


def test_edits_undo_redo_and_history(store):
    pair = pair_in(store)
    first = store.add(pair, 1, 2, 3, 4, "ann")
    second = store.add(pair, 5, 6, 7, 8, "bob")
    store.move(first, 1.5, 2.5, 3.5, 4.5, "ann")
    store.delete(second, "ann")
    assert coordinates(store, pair) == [(1.5, 2.5, 3.5, 4.5)]
    assert store.undo(pair) and coordinates(store, pair) == [(1.5, 2.5, 3.5, 4.5), (5, 6, 7, 8)]
    assert store.undo(pair) and coordinates(store, pair)[0] == (1, 2, 3, 4)
    assert store.redo(pair) and coordinates(store, pair)[0] == (1.5, 2.5, 3.5, 4.5)
    store.add(pair, 9, 9, 9, 9, "ann")  # a new edit ends the redo chain ...
    assert not store.redo(pair)
    kinds = [(kind, undone) for kind, _, undone in store.history(pair)]
    assert kinds == [
        ("add", False),
        ("add", False),
        ("move", False),
        ("delete", True),
        ("add", False),
    ]
    assert store.landmarks(pair)[1].annotator == "bob"  # ... but nothing was erased
    with pytest.raises(StoreError, match="no landmark"):
        store.move(10_000, 0, 0, 0, 0, "ann")


def test_images_are_identified_by_content_and_size(store):
    image = store.image("c" * 64, 10, 20)
    assert store.image("c" * 64, 10, 20) == image
    with pytest.raises(StoreError, match="stored as 10x20"):
        store.image("c" * 64, 20, 10)
    assert store.image_record(image).width == 10
    pair = pair_in(store)
    assert pair_in(store) == pair and store.pairs("demo")[0].name == "a-b"


def test_points_outside_unknown_pairs_and_unsafe_names_are_refused(store):
    pair = pair_in(store)  # image 0 is 640x480, image 1 800x600
    store.add(pair, -0.5, 479.5, 799.5, 0, "ann")  # the outer edges of the border pixels
    for outside, where in (((640, 10, 5, 5), "image 0"), ((5, 5, 5, 600.2), "image 1")):
        with pytest.raises(StoreError, match=f"outside {where}"):
            store.add(pair, *outside, "ann")
    with pytest.raises(StoreError, match="outside image 0"):
        store.add(pair, float("nan"), 1, 1, 1, "ann")
    landmark = store.add(pair, 1, 1, 1, 1, "ann")
    with pytest.raises(StoreError, match="outside image 1"):
        store.move(landmark, 1, 1, 900, 1, "ann")
    assert coordinates(store, pair)[-1] == (1, 1, 1, 1)  # the refused move changed nothing
    with pytest.raises(StoreError, match="no image pair with id 999"):
        store.add(999, 1, 1, 1, 1, "ann")
    with pytest.raises(StoreError, match="needs an annotator"):
        store.add(pair, 1, 1, 1, 1, "  ")
    image = store.image("d" * 64, 10, 10)
    for name in ("../../etc/passwd", "a/b", "a\\b", ".hidden", "", "x" * 121, "tab\there"):
        with pytest.raises(StoreError, match="not allowed"):
            store.add_pair("demo", name, image, image)
        with pytest.raises(StoreError, match="not allowed"):
            store.project(name)
    with pytest.raises(StoreError, match="no image with id"):
        store.add_pair("demo", "ok", image, 12345)


def test_a_version_1_database_is_migrated_in_place(tmp_path):
    path = tmp_path / "old.sqlite"
    db = sqlite3.connect(path)
    db.executescript(MIGRATIONS[1] + "; PRAGMA user_version = 1;")
    db.execute("INSERT INTO projects (name, created_at) VALUES ('p', 'then')")
    db.execute("INSERT INTO images (sha256, width, height) VALUES ('e', 100, 50)")
    db.execute("INSERT INTO pairs (project_id, image0_id, image1_id, name) VALUES (1, 1, 1, 'x')")
    db.commit()
    db.close()
    with LandmarkStore(path) as store:
        assert store.schema_version() == SCHEMA_VERSION == 3
        (pair,) = store.pairs("p")
        assert pair.name == "x" and pair.diagonal1 is None
        store.add(pair.id, 1, 1, 2, 2, "ann")  # and it is writable
        assert store.project_model("p") is None
        store.set_project_model("p", "fundamental")
        assert store.project_model("p") == "fundamental"
    with LandmarkStore(path) as store:  # opening again migrates nothing twice
        assert len(store.landmarks(pair.id)) == 1


def test_schema_is_versioned_and_newer_databases_are_refused(tmp_path):
    path = tmp_path / "gt.sqlite"
    with LandmarkStore(path) as store:
        assert store.schema_version() == SCHEMA_VERSION
    db = sqlite3.connect(path)
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    db.close()
    with pytest.raises(StoreError, match="Upgrade"):
        LandmarkStore(path)


WRITER = """
import sys
from annotate.store import LandmarkStore
store = LandmarkStore(sys.argv[1])
images = store.image("a" * 64, 640, 480), store.image("b" * 64, 640, 480)
pair = store.add_pair("demo", "a-b", *images)
for i in range(int(sys.argv[3])):
    landmark = store.add(pair, i % 400, i % 400, i % 400, i % 400, sys.argv[2])
    print(landmark, flush=True)
"""


def test_several_processes_annotating_at_once_lose_nothing(tmp_path):
    path = tmp_path / "gt.sqlite"
    writers = [
        subprocess.Popen(
            [sys.executable, "-c", WRITER, str(path), f"annotator{i}", "60"],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            text=True,
        )
        for i in range(4)
    ]
    reported = [set(map(int, w.communicate(timeout=120)[0].split())) for w in writers]
    assert all(w.returncode == 0 for w in writers)
    with LandmarkStore(path) as store:
        (pair,) = [p.id for p in store.pairs("demo")]
        stored = store.landmarks(pair)
    assert len(stored) == 240 and {m.id for m in stored} == set().union(*reported)
    assert {m.annotator for m in stored} == {f"annotator{i}" for i in range(4)}


def test_a_writer_killed_mid_edit_loses_no_committed_edit(tmp_path):
    path = tmp_path / "gt.sqlite"
    writer = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path), "victim", "100000"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    committed = []
    deadline = time.monotonic() + 60
    while len(committed) < 200 and time.monotonic() < deadline:
        committed.append(int(writer.stdout.readline()))
    os.kill(writer.pid, signal.SIGKILL)
    writer.wait()
    assert len(committed) >= 200
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    db.close()
    with LandmarkStore(path) as store:
        stored = {m.id for m in store.landmarks(store.pairs("demo")[0].id)}
    assert set(committed) <= stored


def test_formats_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    points0, points1 = rng.uniform(0, 500, (12, 2)), rng.uniform(0, 500, (12, 2))
    formats.write_anhir(tmp_path / "a.csv", points0)
    np.testing.assert_array_equal(formats.read_anhir(tmp_path / "a.csv"), points0)
    formats.write_bigwarp(tmp_path / "bw.csv", points0, points1)
    moving, fixed = formats.read_bigwarp(tmp_path / "bw.csv")
    np.testing.assert_array_equal(moving, points0)
    np.testing.assert_array_equal(fixed, points1)
    formats.write_corrs(tmp_path / "corrs.txt", points0, points1)
    back0, back1 = formats.read_corrs(tmp_path / "corrs.txt")
    np.testing.assert_array_equal(back0, points0)
    np.testing.assert_array_equal(back1, points1)
    image = {"sha256": "a" * 64, "width": 640, "height": 480, "path": "a.png"}
    formats.write_json(tmp_path / "pair.json", "a-b", image, image, points0, points1, ["ann"] * 12)
    record = formats.read_json(tmp_path / "pair.json")
    np.testing.assert_array_equal(record["points1"], points1)
    assert record["convention"].startswith("pixels of the original images")


@pytest.mark.data
def test_reads_the_shipped_formats(data_dir):
    kidney = formats.read_anhir(
        data_dir / "histology/birl/data-images/rat-kidney_/scale-5pc/Rat-Kidney_HE.csv"
    )
    assert kidney.shape == (71, 2)
    corrs0, corrs1 = formats.read_corrs(data_dir / "multimodal/wxbs/WGSBS/kettle/corrs.txt")
    assert corrs0.shape == corrs1.shape and len(corrs0) > 10
