import numpy as np
import pytest

from matchers.types import Matches


def test_empty_is_valid_and_has_shapes():
    empty = Matches.empty()
    assert len(empty) == 0
    assert empty.kpts0.shape == (0, 2) and empty.kpts1.shape == (0, 2)
    assert empty.confidence.shape == (0,)


def test_arrays_are_private_readonly_float32_copies():
    source = np.array([[1.0, 2.0], [3.0, 4.0]])
    matches = Matches(source, source + 1, [0.5, 0.9])
    source[0, 0] = 100.0
    assert matches.kpts0[0, 0] == 1.0 and matches.kpts0.dtype == np.float32
    with pytest.raises(ValueError):
        matches.kpts0[0, 0] = 5.0
    assert source.flags.writeable


@pytest.mark.parametrize(
    "kpts0,kpts1,confidence",
    [
        (np.zeros((3, 2)), np.zeros((2, 2)), np.zeros(3)),
        (np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3)),
        (np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(4)),
    ],
)
def test_rejects_inconsistent_shapes(kpts0, kpts1, confidence):
    with pytest.raises(ValueError):
        Matches(kpts0, kpts1, confidence)


def test_strongest_and_above_keep_correspondence():
    kpts0 = np.arange(10, dtype=float).reshape(5, 2)
    matches = Matches(kpts0, kpts0 * 10, [0.1, 0.9, 0.5, 0.7, 0.3])
    top = matches.strongest(2)
    np.testing.assert_allclose(top.confidence, [0.9, 0.7])
    np.testing.assert_allclose(top.kpts1, top.kpts0 * 10)
    assert len(matches.above(0.5)) == 3
    assert len(matches.strongest(None)) == 5
