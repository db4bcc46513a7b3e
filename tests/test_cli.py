"""The command line end to end on generated data."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import textured_image
from PIL import Image

from app.cli import main
from matchers import REGISTRY
from matchers.geometry import warp_image
from matchers.settings import MatchSettings

A_0to1 = np.array([[0.9, -0.2, 40.0], [0.2, 0.9, 10.0]])


@pytest.fixture
def pair_files(tmp_path):
    image0 = textured_image(240, 320, seed=3)
    image1 = warp_image(image0, A_0to1, (320, 240))
    paths = tmp_path / "a.png", tmp_path / "b.png"
    Image.fromarray(image0).save(paths[0])
    Image.fromarray(image1).save(paths[1])
    return paths


def test_match_writes_consistent_exports(pair_files, tmp_path, capsys):
    out = tmp_path / "out"
    assert (
        main(
            [
                "match",
                str(pair_files[0]),
                str(pair_files[1]),
                "--model",
                "affine",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "inliers" in capsys.readouterr().out
    names = {p.name for p in out.iterdir()}
    assert {
        "settings.json",
        "matches.csv",
        "matches.json",
        "transform.json",
        "matches.png",
        "inliers.png",
        "warped.png",
        "fusion_blend.png",
        "fusion_checkerboard.png",
        "fusion_difference.png",
        "fusion_false_colour.png",
        "fusion_edges.png",
    } == names
    rows = list(csv.DictReader(open(out / "matches.csv")))
    matches = json.loads((out / "matches.json").read_text())
    transform = json.loads((out / "transform.json").read_text())
    assert len(rows) == matches["num_matches"] == transform["num_matches"] > 20
    assert sum(int(r["inlier"]) for r in rows) == transform["num_inliers"] == sum(matches["inlier"])
    assert transform["num_inliers"] > 2 * transform["chance_inliers"] and not transform["warning"]
    assert matches["image0"]["width"] == 320 and len(matches["image0"]["sha256"]) == 64
    np.testing.assert_allclose(
        np.array(transform["matrix"])[:2], A_0to1, atol=0.05 * np.abs(A_0to1).max()
    )
    warped = np.array(Image.open(out / "warped.png"))
    assert warped.shape == (240, 320, 3)


def test_match_with_fundamental_writes_the_rectified_pair(pair_files, tmp_path):
    out = tmp_path / "f"
    assert (
        main(
            [
                "match",
                str(pair_files[0]),
                str(pair_files[1]),
                "--model",
                "fundamental",
                "--method",
                "magsac",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    transform = json.loads((out / "transform.json").read_text())
    assert transform["model"] == "fundamental" and "x1^T F x0" in transform["meaning"]
    assert not (out / "warped.png").exists()


def test_match_refuses_a_bad_file_with_a_message(pair_files, tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"GIF89a not really")
    assert main(["match", str(bad), str(pair_files[1]), "--out", str(tmp_path / "x")]) == 2
    assert "not a recognised image" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_too_few_matches_still_exports(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    Image.fromarray(np.zeros((64, 64), np.uint8)).save(blank)
    out = tmp_path / "blank_out"
    assert main(["match", str(blank), str(blank), "--out", str(out)]) == 0
    assert "needs at least" in capsys.readouterr().out
    transform = json.loads((out / "transform.json").read_text())
    assert transform["success"] is False and transform["matrix"] is None


def make_srif_layout(folder, count=3):
    folder.mkdir()
    for i in range(1, count + 1):
        image0 = textured_image(240, 320, seed=10 + i)
        Image.fromarray(image0).save(folder / f"pair{i}_1.png")
        Image.fromarray(warp_image(image0, A_0to1, (320, 240))).save(folder / f"pair{i}_2.png")
        np.savetxt(folder / f"gt_{i}.txt", A_0to1)


def test_eval_prints_table_and_writes_reports(tmp_path, capsys):
    make_srif_layout(tmp_path / "Synthetic")
    out = tmp_path / "report"
    assert (
        main(
            [
                "eval",
                str(tmp_path / "Synthetic"),
                "--matcher",
                "sift",
                "--matcher",
                "orb",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "srif/Synthetic" in table and "SR@20" in table
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert [row["matcher"] for row in summary] == ["sift", "orb"]
    assert all(float(row["SR@5"]) == 1.0 for row in summary)
    pairs = list(csv.DictReader(open(out / "pairs.csv")))
    assert len(pairs) == 6
    assert all(int(r["num_inliers"]) > 2 * int(r["chance_inliers"]) > 0 for r in pairs)
    assert (out / "success_rate.png").stat().st_size > 5000


def test_eval_registers_a_target_turned_by_90_degrees(tmp_path):
    folder, out = tmp_path / "Turned", tmp_path / "report"
    folder.mkdir()
    image0 = textured_image(240, 320, seed=3)
    Image.fromarray(image0).save(folder / "pair1_1.png")
    turned = np.rot90(warp_image(image0, A_0to1, (320, 240)))  # counter-clockwise
    Image.fromarray(np.ascontiguousarray(turned)).save(folder / "pair1_2.png")
    turn = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 319.0], [0.0, 0.0, 1.0]])
    np.savetxt(folder / "gt_1.txt", (turn @ np.vstack([A_0to1, [0, 0, 1]]))[:2])
    assert main(["eval", str(folder), "--out", str(out)]) == 0  # the default pre-alignment
    (row,) = csv.DictReader(open(out / "pairs.csv"))
    assert float(row["error_px"]) < 5.0


def test_eval_on_a_folder_without_datasets(tmp_path, capsys):
    assert main(["eval", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "no dataset" in capsys.readouterr().err


def test_list_and_console_script():
    completed = subprocess.run(
        [sys.executable, "-m", "app.cli", "list"], capture_output=True, text=True, check=True
    )
    for name in REGISTRY:
        assert name in completed.stdout


def test_an_exports_settings_replay_the_same_result(pair_files, tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    options = ["--matcher", "sift", "--resize", "320", "--model", "homography"]
    assert main(["match", *map(str, pair_files), *options, "--out", str(first)]) == 0
    settings = json.loads((first / "settings.json").read_text())
    assert settings["matcher"] == "sift" and settings["matcher_options"] == {"resize_max": 320}
    assert settings["estimator"]["model"] == "homography"
    replay = ["match", *map(str, pair_files), "--settings", str(first / "settings.json")]
    assert main([*replay, "--out", str(second)]) == 0
    for name in ("matches.csv", "settings.json"):
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    transforms = [json.loads((folder / "transform.json").read_text()) for folder in (first, second)]
    assert transforms[0]["matrix"] == transforms[1]["matrix"]
    (tmp_path / "bad.json").write_text('{"matcher": "sift", "colour": "blue"}')
    assert main([*replay[:3], "--settings", str(tmp_path / "bad.json")]) == 2


def test_settings_naming_the_removed_quarter_turns_say_what_replaced_them(tmp_path, capsys):
    old = {**MatchSettings("sift").to_dict(), "prealign": "quarter-turns"}
    with pytest.raises(ValueError, match="removed: the default global pre-alignment searches"):
        MatchSettings.from_dict(old)
    (tmp_path / "old.json").write_text(json.dumps(old))
    pair = [str(tmp_path / "a.png"), str(tmp_path / "b.png")]  # never read: settings first
    assert main(["match", *pair, "--settings", str(tmp_path / "old.json")]) == 2
    assert "quarter-turns pre-alignment was removed" in capsys.readouterr().err
