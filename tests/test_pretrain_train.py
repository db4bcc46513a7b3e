"""ELoFTR's losses on hand-computed cases, the training pass of the model, and the
``matchanything train`` CLI: a tiny run, its checkpoint and an exact resume."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import TINY_MODEL, tiny_train_config

from app.cli import main
from matchers.eloftr import ELoFTR, build_model
from pretrain.config import load_config
from pretrain.losses import focal_loss, subpixel_l2


def test_focal_loss_by_hand():
    confidence = torch.tensor([[0.5, 0.1], [0.2, 0.9]])
    positive = torch.tensor([[True, False], [False, True]])
    pos = [-0.25 * 0.5**2 * math.log(0.5), -0.25 * 0.1**2 * math.log(0.9)]
    neg = [-0.25 * 0.1**2 * math.log(0.9), -0.25 * 0.2**2 * math.log(0.8)]
    expected = np.mean(pos) + 2.0 * np.mean(neg)
    assert focal_loss(confidence, positive, 0.25, 2.0, 2.0).item() == pytest.approx(expected)
    only_positive = focal_loss(confidence, positive, 0.25, 2.0, 0.0).item()
    assert only_positive == pytest.approx(np.mean(pos))
    # gamma 0, alpha 1: plain cross-entropy of the positives
    assert focal_loss(confidence, positive, 1.0, 0.0, 0.0).item() == pytest.approx(
        -(math.log(0.5) + math.log(0.9)) / 2
    )
    assert focal_loss(confidence, torch.zeros_like(positive), 0.25, 2.0, 0.0).item() == 0.0


def test_subpixel_l2_by_hand():
    predicted = torch.tensor([[0.5, 0.0], [0.0, 0.0], [1.0, 1.0]])
    target = torch.tensor([[0.0, 0.5], [3.0, 0.0], [float("nan"), 0.0]])
    # only the first row's target is reachable: (0.5^2 + 0.5^2)
    assert subpixel_l2(predicted, target).item() == pytest.approx(0.5)
    assert subpixel_l2(predicted[1:], target[1:]).item() == 0.0


def test_supervised_pass_exposes_the_training_outputs():
    torch.manual_seed(0)
    model = ELoFTR(TINY_MODEL).train()
    images = torch.rand(2, 1, 64, 64), torch.rand(2, 1, 64, 64)
    ids = torch.tensor([0, 1, 1]), torch.tensor([10, 20, 27]), torch.tensor([11, 20, 35])
    out = model.supervised(*images, *ids)
    assert out["conf_matrix"].shape == (2, 64, 64)
    assert out["conf_matrix_f"].shape == (3, 64, 64)
    # coarse keypoints are the cells' origins; the stage-1 point stays inside its cell
    np.testing.assert_array_equal(out["mkpts0_c"][0].numpy(), [16, 8])
    assert ((out["stage1_mkpts0"] - out["mkpts0_c"]).abs() <= 3.5).all()
    (out["conf_matrix"].sum() + out["subpix_offset"].sum()).backward()
    assert model.backbone.layer0.rbr_dense.conv.weight.grad.abs().sum() > 0


def _tiny_config(tmp_path, steps: int):
    return tiny_train_config(
        tmp_path, steps, {"log_every": 1, "checkpoint_every": 2, "sample_every": 2}
    )


def test_train_cli_resumes_from_the_saved_step(tmp_path):
    config = _tiny_config(tmp_path, steps=4)
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert main(["train", str(config), "--out", str(straight)]) == 0
    assert main(["train", str(config), "--out", str(resumed), "--steps", "2"]) == 0
    state = torch.load(resumed / "checkpoint.pt", weights_only=True)
    assert state["step"] == 2
    assert main(["train", str(config), "--out", str(resumed), "--resume"]) == 0
    log = [json.loads(line) for line in (resumed / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4]  # continued at 3, nothing repeated
    assert torch.load(resumed / "checkpoint.pt", weights_only=True)["step"] == 4
    # same data and updates as the uninterrupted run
    a = torch.load(straight / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(resumed / "checkpoint.pt", weights_only=True)["model"]
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-5) for k in a)
    for name in ("config.json", "data_manifest.json", "model.safetensors"):
        assert (resumed / name).is_file()
    assert sorted(p.name for p in (resumed / "samples").iterdir()) == [
        "step_000000.png",
        "step_000002.png",
    ]
    assert {"loss", "coarse", "fine", "subpixel", "lr", "sources", "stimuli"} <= set(log[0])
    # the exported weights carry their architecture and load into the matcher's builder
    model = build_model(resumed / "model.safetensors", fuse=True)
    assert model.conf["d_model"] == TINY_MODEL["d_model"]


def test_variant_configs_override_their_base(tmp_path):
    root = Path(__file__).resolve().parents[1] / "configs" / "train"
    tiny = load_config(root / "tiny.json")
    ablation = load_config(root / "tiny-no-stimulus.json")
    assert tiny.stimulus.probability > 0 and ablation.stimulus.probability == 0
    assert ablation.model == tiny.model and ablation.optim == tiny.optim
    assert ablation.data == tiny.data
    orientation = load_config(root / "tiny-orientation.json")
    orientation_ablation = load_config(root / "tiny-orientation-no-stimulus.json")
    assert orientation.model == {**tiny.model, "input": "orientation"}
    assert orientation_ablation.model == orientation.model
    assert orientation_ablation.optim == orientation.optim
    assert orientation.stimulus.probability > 0 == orientation_ablation.stimulus.probability
    full = load_config(root / "full.json")
    assert full.model == {} and full.run.device == "cuda"
    with pytest.raises(ValueError, match="unknown"):
        load_config(root / "tiny.json", {"optim": {"stepz": 3}})


def test_side_by_side_configs_differ_only_in_what_they_compare():
    root = Path(__file__).resolve().parents[1]
    configs = root / "configs" / "train"
    shipped = root / "assets" / "eloftr_tiny"
    shipped_steps = sum(
        json.loads((folder / "train_config.json").read_text())["optim"]["steps"]
        for folder in (shipped / "stage1", shipped)
    )
    long = load_config(configs / "tiny-orientation-long.json")
    assert long.optim.steps >= 5 * shipped_steps and long.run.checkpoint_every <= 100
    assert long.model == load_config(configs / "tiny-orientation.json").model
    assert "paired" not in long.data.weights
    inputs = {}
    for name in ("orientation", "selfsim", "both"):
        paired = load_config(configs / f"tiny-paired-{name}.json")
        assert paired.optim == long.optim and paired.run == long.run  # the same budget
        assert paired.stimulus == long.stimulus
        assert paired.data.weights["paired"] > 0 and paired.data.paired
        assert {**paired.model, "input": "orientation"} == long.model
        inputs[name] = paired.model["input"]
        # apart from the paired source and the weight it takes, the same data
        keep = {"weights", "paired"}
        assert {k: v for k, v in vars(paired.data).items() if k not in keep} == {
            k: v for k, v in vars(long.data).items() if k not in keep
        }
    assert inputs == {
        "orientation": "orientation",
        "selfsim": "self_similarity",
        "both": "orientation+self_similarity",
    }


def test_narrow_configs_change_only_the_widths_of_their_wide_counterparts():
    configs = Path(__file__).resolve().parents[1] / "configs" / "train"
    narrow_widths = {"block_dims": [16, 32, 64], "d_model": 64}
    for wide_name in ("tiny-paired-selfsim", "tiny-selfsim-long", "tiny-paired-orientation"):
        wide = load_config(configs / f"{wide_name}.json")
        narrow = load_config(configs / f"{wide_name.replace('tiny-', 'tiny16-')}.json")
        assert narrow.model == {**wide.model, **narrow_widths}
        assert (narrow.data, narrow.optim, narrow.run) == (wide.data, wide.optim, wide.run)
        assert narrow.stimulus == wide.stimulus


def test_train_starts_from_given_weights_and_refuses_other_architectures(tmp_path, capsys):
    config = _tiny_config(tmp_path, steps=2)
    first = tmp_path / "first"
    assert main(["train", str(config), "--out", str(first)]) == 0
    raw = json.loads(config.read_text())
    raw["run"]["init"] = str(first / "model.safetensors")
    raw["optim"]["lr"] = 0.0  # no update: the run must keep the weights it started from
    started = tmp_path / "started.json"
    started.write_text(json.dumps(raw))
    second = tmp_path / "second"
    assert main(["train", str(started), "--out", str(second)]) == 0
    a = build_model(first / "model.safetensors", fuse=False).state_dict()
    b = build_model(second / "model.safetensors", fuse=False).state_dict()
    convs = [k for k in a if k.endswith("conv.weight")]
    assert convs and all(torch.equal(a[k], b[k]) for k in convs)
    raw["model"] = {**TINY_MODEL, "d_model": 16}
    started.write_text(json.dumps(raw))
    assert main(["train", str(started), "--out", str(tmp_path / "third")]) != 0
    assert "does not fit ELoFTR" in capsys.readouterr().err
