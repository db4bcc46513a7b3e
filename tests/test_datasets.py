"""Dataset loaders read the ground truth with the right direction and convention."""

import numpy as np
import pytest

from evaluation.datasets import EvalPair, discover, harvard_transform, parse_positions
from evaluation.runner import dataset_settings, evaluate, evaluate_pair
from matchers import create_matcher
from matchers.geometry import EstimatorOptions, symmetric_epipolar_distance

pytestmark = pytest.mark.data


def only(datasets, name):
    (dataset,) = [d for d in datasets if d.name == name]
    return dataset


def test_parse_positions():
    assert parse_positions("1-3,7") == [1, 2, 3, 7]
    assert parse_positions(None) is None
    with pytest.raises(ValueError, match="bad pair selection"):
        parse_positions("one")


def test_discovers_every_layout(data_dir):
    names = {d.name for d in discover(data_dir)}
    expected = {
        "srif/Optical-Optical",
        "srif/Optical-Map",
        "harvard/CT-MRI",
        "harvard/PET-MRI",
        "harvard/SPECT-MRI",
        "birl/histol",
        "birl/mix",
        "oxford/graf",
        "oxford/bikes_leuven",
        "wxbs/wxbs",
    }
    assert expected <= names


def test_srif_reads_ten_pairs_with_affine_gt(data_dir):
    dataset = discover(data_dir / "multimodal/srif/Optical-Optical")[0]
    assert len(dataset.pairs) == 10 and dataset.model == "affine"
    assert [p.name for p in dataset.pairs[:2]] == ["pair1", "pair2"]
    np.testing.assert_allclose(dataset.pairs[0].H_0to1[2], [0, 0, 1])
    assert dataset.select([1, 3]).pairs[1].name == "pair3"


def test_harvard_transforms_are_seeded_per_pair(data_dir):
    a = discover(data_dir / "multimodal/harvard/CT-MRI", seed=0)[0]
    b = discover(data_dir / "multimodal/harvard/CT-MRI", seed=0)[0].select([2])
    c = discover(data_dir / "multimodal/harvard/CT-MRI", seed=1)[0]
    np.testing.assert_array_equal(a.pairs[1].H_0to1, b.pairs[0].H_0to1)
    assert not np.allclose(a.pairs[1].H_0to1, c.pairs[1].H_0to1)


def test_harvard_transform_ranges():
    rng = np.random.default_rng(0)
    for _ in range(200):
        H = harvard_transform(256, 256, rng)
        scale = np.sqrt(abs(np.linalg.det(H[:2, :2])))
        angle = np.degrees(np.arctan2(H[1, 0], H[0, 0]))
        assert 0.75 <= scale <= 1.33 and abs(angle) <= 50
        centre = np.array([127.5, 127.5])
        moved = H[:2, :2] @ centre + H[:2, 2] - centre
        assert (np.abs(moved) <= 0.2 * 256 + 1e-9).all()


def test_harvard_gt_direction_same_modality(data_dir):
    """MRI against its own warped copy: SIFT must find the synthetic transform."""
    dataset = discover(data_dir / "multimodal/harvard/CT-MRI")[0]
    pair = dataset.pairs[0]
    same = EvalPair(
        pair.name, pair.path1, pair.path1, H_0to1=pair.H_0to1, synthetic_H1=pair.synthetic_H1
    )
    result = evaluate_pair(create_matcher("sift"), dataset_settings("sift", dataset), dataset, same)
    assert result.error < 3.0


def test_birl_pairs_landmarks_and_diagonal(data_dir):
    histol = only(discover(data_dir / "histology/birl"), "birl/histol")
    kidney = histol.pairs[0]
    assert len(kidney.points0) == len(kidney.points1) == 69  # 71 vs 69: first min(n)
    assert kidney.diagonal1 == pytest.approx(1405.1)
    mix = only(discover(data_dir / "histology/birl"), "birl/mix")
    assert mix.pairs[0].diagonal1 == pytest.approx(np.hypot(800, 600))


def test_birl_rigid_artificial_pair_is_solved(data_dir):
    mix = only(discover(data_dir / "histology/birl"), "birl/mix").select([1])
    (result,) = evaluate(create_matcher("sift"), dataset_settings("sift", mix), mix)
    assert result.rtre["mean"] < 0.01


def test_oxford_and_wxbs_layouts(data_dir):
    bikes = discover(data_dir / "homography/bikes_leuven")[0]
    assert {p.name for p in bikes.pairs} == {"bikes1-2", "bikes1-3", "leuven1-2", "leuven1-3"}
    wxbs = discover(data_dir / "multimodal/wxbs")[0]
    assert wxbs.protocol == "epipolar" and len(wxbs.pairs) == 4
    for pair in wxbs.pairs:
        # The GT correspondences are consistent with one epipolar geometry.
        fit = EstimatorOptions("fundamental", "lmeds").fit(pair.points0, pair.points1)
        assert np.median(symmetric_epipolar_distance(pair.points0, pair.points1, fit.matrix)) < 3.0


def test_same_seed_same_pairs_same_numbers(data_dir):
    datasets = [
        discover(data_dir / "multimodal/harvard/PET-MRI", seed=3)[0].select([1, 2]),
        discover(data_dir / "multimodal/srif/Optical-Optical")[0].select([1, 2]),
    ]
    runs = [
        [
            r.error
            for d in datasets
            for r in evaluate(create_matcher("orb"), dataset_settings("orb", d), d)
        ]
        for _ in range(2)
    ]
    assert runs[0] == runs[1]
