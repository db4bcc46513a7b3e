"""The transformers layout of MatchAnything-ELoFTR (``zju-community/matchanything_eloftr``,
EfficientLoFTR names) loads strictly and gives the same outputs as the official layout."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from matchers.eloftr import build_model
from matchers.eloftr.checkpoint import checkpoint_name
from matchers.weights import WeightsError, read_state_dict

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "reference"
CHECKPOINT = REFERENCE / "eloftr_random.ckpt"
KEYS = REFERENCE / "transformers_eloftr_keys.txt"


@pytest.fixture(scope="module")
def official_to_transformers() -> dict[str, str]:
    """official key -> transformers key, as the fixture lists them (its 4th column)."""
    if not (KEYS.exists() and CHECKPOINT.exists()):
        pytest.skip(f"reference fixtures not found at {REFERENCE}")
    rows = [line.split("\t") for line in KEYS.read_text().splitlines() if not line.startswith("#")]
    return {official: name for name, _, _, official in rows}


def transformers_file(tmp_path, mapping, edit=lambda state: state) -> Path:
    """The reference weights renamed to transformers' names, as a safetensors file."""
    state = {mapping[k]: v.contiguous() for k, v in read_state_dict(CHECKPOINT).items()}
    path = tmp_path / "model.safetensors"
    save_file(edit(state), str(path))
    return path


def test_every_transformers_key_maps_to_its_official_name(official_to_transformers):
    assert len(official_to_transformers) == 447
    for official, name in official_to_transformers.items():
        assert checkpoint_name(name) == official.removeprefix("matcher.")


def test_transformers_layout_gives_the_same_outputs(official_to_transformers, tmp_path):
    path = transformers_file(tmp_path, official_to_transformers)
    assert set(read_state_dict(path)) == set(official_to_transformers.values())
    io = torch.load(REFERENCE / "eloftr_io.pt", weights_only=True)
    theirs, ours = build_model(path), build_model(CHECKPOINT)
    with torch.inference_mode():
        a = theirs(io["image0"], io["image1"], 0.002)
        b = ours(io["image0"], io["image1"], 0.002)
    assert len(a["mkpts1_f"]) > 100
    for key in ("mkpts0_f", "mkpts1_f", "mconf"):
        assert torch.equal(a[key], b[key])


def test_transformers_layout_with_a_missing_or_extra_key_is_refused(
    official_to_transformers, tmp_path
):
    dropped = "refinement_layer.out_conv.weight"

    def drop(state):
        del state[dropped]
        return state

    with pytest.raises(WeightsError, match=r"1 missing \(fine_preprocess.layer3_outconv.weight\)"):
        build_model(transformers_file(tmp_path, official_to_transformers, drop))

    def extra(state):
        return {**state, "efficientloftr.extra_head.weight": torch.zeros(2)}

    with pytest.raises(WeightsError, match=r"1 unexpected \(efficientloftr.extra_head.weight\)"):
        build_model(transformers_file(tmp_path, official_to_transformers, extra))
