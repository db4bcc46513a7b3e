"""Model selection without the evaluation sets (``pretrain/selection.py``): the fit error, the
fixed sets, and a run that scores itself as it trains without changing its training."""

from __future__ import annotations

import json

import numpy as np
import torch
from helpers import tiny_train_config

from matchers.eloftr import build_model
from matchers.types import Matches
from pretrain.config import load_config
from pretrain.pair import TrainPair
from pretrain.selection import (
    Selection,
    draw_sets,
    fit_error,
    rotation_deg,
    score,
    selection_score,
)
from pretrain.train import train

SMALL = Selection(size=128, pairs=2)


def _shifted_pair(dx: float, dy: float) -> TrainPair:
    ys, xs = np.mgrid[0:64, 0:64].astype(np.float32)
    flow = np.dstack([xs + dx, ys + dy])
    image = np.zeros((64, 64, 3), np.uint8)
    return TrainPair(image, image, flow, flow, "test")


def test_the_fit_error_is_zero_for_true_matches_and_inf_without_a_fit():
    pair = _shifted_pair(3.0, -2.0)
    points = np.array([[5, 5], [50, 8], [10, 55], [40, 40], [30, 12]], np.float32)
    true = Matches(points, points + [3.0, -2.0], np.ones(len(points), np.float32))
    assert fit_error(pair, true) < 1e-3
    wrong = Matches(points, points + [9.0, 1.0], np.ones(len(points), np.float32))
    assert abs(fit_error(pair, wrong) - np.hypot(6.0, 3.0)) < 1e-3
    assert fit_error(pair, Matches(points[:3], points[:3], np.ones(3, np.float32))) == np.inf


def test_the_rotation_of_a_pair_is_read_from_its_flow():
    assert rotation_deg(_shifted_pair(3.0, -2.0)) < 1e-3
    ys, xs = np.mgrid[0:64, 0:64].astype(np.float32)
    for degrees in (35.0, -120.0):
        c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
        flow = 1.3 * np.dstack([c * xs - s * ys, s * xs + c * ys]) + 7.0  # scaled, shifted
        flow[:8] = np.nan  # pixels without ground truth are left out
        pair = TrainPair(*(np.zeros((64, 64, 3), np.uint8),) * 2, flow, flow, "test")
        assert abs(rotation_deg(pair) - abs(degrees)) < 1e-2


def test_the_sets_are_the_same_on_every_draw(data_dir):
    first, second = draw_sets(SMALL), draw_sets(SMALL)
    assert list(first) == ["paired, held apart", "synthetic", "bi-temporal"]
    for name in first:
        assert len(first[name]) == SMALL.pairs
        for a, b in zip(first[name], second[name], strict=True):
            assert a.image0.shape == (SMALL.size, SMALL.size, 3)
            np.testing.assert_array_equal(a.image1, b.image1)
    assert {p.source for p in first["paired, held apart"] + first["bi-temporal"]} == {"paired"}


def _config(tmp_path, validate_every: int):
    run = {"checkpoint_every": 4, "sample_every": 10, "validate_every": validate_every}
    return load_config(tiny_train_config(tmp_path, 4, run, f"validate{validate_every}.json"))


def test_a_run_scores_itself_keeps_the_best_and_trains_as_without(data_dir, tmp_path):
    validated, plain = tmp_path / "validated", tmp_path / "plain"
    train(_config(tmp_path, 2), validated, selection=SMALL)
    train(_config(tmp_path, 0), plain)
    log = validated / "validation.jsonl"
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["step"] for r in records] == [2, 4]
    assert set(records[0]["sets"]) == {"paired, held apart", "synthetic", "bi-temporal"}
    best = max(records, key=lambda r: (r["score"], r["step"]))
    sets = draw_sets(SMALL)
    kept = score(validated / "best.safetensors", sets, SMALL)
    assert selection_score(kept) == best["score"]
    assert build_model(validated / "best.safetensors", fuse=True).conf["d_model"] == 32
    assert not (validated / "snapshot.safetensors").exists()
    for record in records:  # each validated step's weights are kept and score as logged
        weights = validated / "validated" / f"step_{record['step']:06d}.safetensors"
        assert selection_score(score(weights, sets, SMALL)) == record["score"]
    assert not (plain / "validation.jsonl").exists()
    # scoring leaves the training alone
    a = torch.load(validated / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(plain / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # a validation lost to an interruption is redone when the run resumes
    log.write_text(json.dumps(records[0]) + "\n")
    train(_config(tmp_path, 2), validated, resume=True, selection=SMALL)
    assert [json.loads(line)["step"] for line in log.read_text().splitlines()] == [2, 4]
