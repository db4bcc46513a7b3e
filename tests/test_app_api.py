"""The app through gradio_client: named endpoints, exports, bad input, several users."""

import csv
import io
import json
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest
from gradio_client import Client, handle_file
from helpers import write_pair
from PIL import Image


def match(client, path0, path1, **settings):
    """/match by name; what is not given keeps the endpoint's defaults."""
    options = {"matcher": "sift", "resize_max": 1600, **settings}
    return client.predict(
        image0=handle_file(str(path0)), image1=handle_file(str(path1)), **options, api_name="/match"
    )


def test_the_default_pre_alignment_finds_a_turned_image(app_url, tmp_path):
    from matchers.metrics import corner_error

    path0, path1, H = write_pair(tmp_path)
    turned = tmp_path / "turned.png"
    Image.fromarray(np.rot90(np.array(Image.open(path1)), 1)).save(turned)  # counter-clockwise
    turn = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 639.0], [0.0, 0.0, 1.0]])
    client = Client(app_url, verbose=False)
    info, *_, transform, _ = match(client, path0, turned, matcher="eloftr-tiny", resize_max=640)
    assert transform["success"] and not transform["warning"]
    assert corner_error(np.array(transform["matrix"]), turn @ H, 640, 480) < 5.0
    assert "Pre-alignment:" in info and transform["prealignment"]["chosen"] is not None


def test_match_reestimate_and_export(app_url, tmp_path):
    path0, path1, _ = write_pair(tmp_path)
    client = Client(app_url, verbose=False)
    info, matches_png, warped_png, fusion_png, certainty_png, transform, download = match(
        client, path0, path1
    )
    assert certainty_png is None  # sparse matcher
    count = transform["num_matches"]
    assert count > 50 and f"**{count} matches**" in info and transform["success"]
    assert download is None
    assert Image.open(warped_png).size == (640, 480)
    assert Image.open(matches_png).size[0] > 1280
    info, *_, transform, _ = client.predict(
        model="homography", method="magsac", threshold=2.0, api_name="/reestimate"
    )
    assert transform["model"] == "homography" and transform["num_matches"] == count
    assert "homography fit" in info
    archive = zipfile.ZipFile(client.predict(api_name="/export"))
    names = set(archive.namelist())
    assert {"matches.csv", "matches.json", "transform.json", "warped.png", "matches.png"} <= names
    rows = list(csv.DictReader(io.StringIO(archive.read("matches.csv").decode())))
    assert len(rows) == count
    assert sum(int(r["inlier"]) for r in rows) == transform["num_inliers"]
    assert json.loads(archive.read("transform.json"))["matrix"] == transform["matrix"]
    assert Image.open(io.BytesIO(archive.read("warped.png"))).size == (640, 480)


def test_corrupt_upload_is_a_message_and_the_app_keeps_serving(app_url, tmp_path):
    path0, path1, _ = write_pair(tmp_path)
    broken = tmp_path / "broken.jpg"
    buffer = io.BytesIO()
    Image.fromarray(np.zeros((300, 300, 3), np.uint8) + 90).save(buffer, format="JPEG")
    broken.write_bytes(buffer.getvalue()[:400])
    text = tmp_path / "notes.png"
    text.write_text("not an image at all")
    client = Client(app_url, verbose=False)
    for bad, message in ((broken, "truncated or corrupt"), (text, "not a recognised image")):
        with pytest.raises(Exception, match=message):
            match(client, bad, path1)
    *_, transform, _ = match(client, path0, path1)
    assert transform["success"]


def test_actions_before_matching_explain_themselves(app_url):
    client = Client(app_url, verbose=False)
    with pytest.raises(Exception, match="Match a pair first"):
        client.predict(model="affine", api_name="/reestimate")
    with pytest.raises(Exception, match="nothing to export"):
        client.predict(api_name="/export")


def test_16bit_tiff_pair(app_url, tmp_path):
    path0, path1, _ = write_pair(tmp_path, dtype=np.uint16)
    info, *_, transform, _ = match(Client(app_url, verbose=False), path0, path1)
    assert "uint16" in info and transform["success"] and transform["num_inliers"] > 30


def test_too_few_matches_is_reported(app_url, tmp_path):
    blank = tmp_path / "blank.png"
    Image.fromarray(np.zeros((120, 160), np.uint8)).save(blank)
    info, _, warped, fusion, _, transform, _ = match(Client(app_url, verbose=False), blank, blank)
    assert "No affine" in info and "needs at least" in info
    assert transform["success"] is False and warped is None and fusion is None


def test_concurrent_users_get_their_own_results(app_url, tmp_path):
    pairs = [write_pair(tmp_path, seed=seed) for seed in (11, 12, 13)]
    results: dict[int, tuple] = {}

    def user(index):
        client = Client(app_url, verbose=False)
        path0, path1, _ = pairs[index]
        info, *_ = match(client, path0, path1)
        results[index] = (info, zipfile.ZipFile(client.predict(api_name="/export")))

    threads = [threading.Thread(target=user, args=(i,)) for i in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert sorted(results) == [0, 1, 2]
    for index, (info, archive) in results.items():
        name = Path(pairs[index][0]).name
        assert name in info
        assert json.loads(archive.read("matches.json"))["image0"]["name"] == name


@pytest.mark.data
def test_evaluate_a_project_through_the_api(app_url, app_database, data_dir):
    from annotate.project import import_samples
    from annotate.store import LandmarkStore
    from evaluation.datasets import load_birl
    from evaluation.runner import dataset_settings, evaluate, summarize
    from matchers.registry import create_matcher

    with LandmarkStore(app_database) as store:  # another writer beside the running app
        import_samples(store, data_dir)
    client = Client(app_url, verbose=False)
    table, plot, files, note = client.predict(
        "birl", ["sift", "orb"], "affine", api_name="/evaluate_project"
    )
    assert "2 pairs of **birl**" in note
    rows = {row[0]: dict(zip(table["headers"], row, strict=True)) for row in table["data"]}
    assert set(rows) == {"sift", "orb"} and rows["sift"]["pairs"] == 2
    table_csv = data_dir / "histology/birl/data-images/pairs-imgs-lnds_histol.csv"
    birl = load_birl(table_csv)
    (published,) = summarize(evaluate(create_matcher("sift"), dataset_settings("sift", birl), birl))
    assert rows["sift"]["rTRE mean"] == round(published.rtre["average_of_mean"], 5)
    assert Path(plot).stat().st_size > 1000
    summary = next(Path(f) for f in files if Path(f).name == "summary.csv")
    assert summary.read_text().count("project/birl") == 2

    *_, files, note = client.predict(
        "birl", ["eloftr-tiny"], "affine", "global", api_name="/evaluate_project"
    )
    assert "pre-alignment: global" in note
    pairs = next(Path(f) for f in files if Path(f).name == "pairs.csv")
    rows = list(csv.DictReader(pairs.open()))
    assert len(rows) == 2 and all(row["matcher"] == "eloftr-tiny" for row in rows)
