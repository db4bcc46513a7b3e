"""Tier 3: relative pose from our matches on KITTI against the ground-truth poses."""

import numpy as np
import pytest

from matchers import create_matcher, load_image
from matchers.metrics import rotation_error_deg, translation_error_deg
from matchers.reconstruction import relative_from_world, two_view_scene
from pretrain.scene_inputs import frames_in, kitti_intrinsics, kitti_poses

pytestmark = pytest.mark.data


def test_relative_pose_on_kitti_matches_ground_truth(data_dir):
    folder = data_dir / "video/kitti_seq1"
    frames = frames_in(folder)
    K = kitti_intrinsics(folder / "calib.txt")
    poses = kitti_poses(folder / "poses.txt")
    matcher = create_matcher("sift")
    rotation, translation = [], []
    for a in range(0, 45, 5):
        b = a + 3
        image0, image1 = load_image(frames[a]), load_image(frames[b])
        result = two_view_scene(image0.rgb, image1.rgb, matcher.match(image0.rgb, image1.rgb), K, K)
        assert result.success, result.reason
        R, t = relative_from_world(*poses[a], *poses[b])
        rotation.append(rotation_error_deg(result.R, R))
        translation.append(translation_error_deg(result.t, t))
    print(
        f"KITTI frame pairs (i, i+3): rotation error median {np.median(rotation):.2f} max "
        f"{np.max(rotation):.2f} deg; translation direction median {np.median(translation):.2f} "
        f"max {np.max(translation):.2f} deg"
    )
    assert np.max(rotation) < 1.0 and np.median(rotation) < 0.3
    assert np.max(translation) < 2.0 and np.median(translation) < 1.0
