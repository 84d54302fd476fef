"""BOP's pose errors, symmetries, matching and recalls against known answers."""

import json

import numpy as np
import pytest

from rgb2cad.geometry.bop_metrics import (
    MSPD_THRESHOLDS,
    MSSD_THRESHOLDS,
    average_recall,
    matched_count,
    mspd,
    mssd,
    symmetry_transforms,
)

CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


def _pose(rotation=None, t=(0.0, 0.0, 10.0)):
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = np.eye(3) if rotation is None else rotation, t
    return pose


def _turn_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_mssd_is_the_largest_vertex_distance_and_the_least_over_symmetries():
    assert mssd(_pose(t=(3, 4, 10)), _pose(), CUBE) == pytest.approx(5.0)
    # A quarter turn about z moves the cube's corners by sqrt(2) * sqrt(2) = 2 at most.
    assert mssd(_pose(_turn_z(np.pi / 2)), _pose(), CUBE) == pytest.approx(2.0)
    # ... and nothing where the quarter turn is one of the model's symmetries.
    quarter = np.eye(4)
    quarter[:3, :3] = _turn_z(np.pi / 2)
    syms = np.stack([np.eye(4), quarter])
    assert mssd(_pose(_turn_z(np.pi / 2)), _pose(), CUBE, syms) == pytest.approx(0.0, abs=1e-12)


def test_mspd_is_the_largest_projected_distance_in_pixels():
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    # A shift of 1 along x moves a point at depth z by 100 / z px: most at the near face.
    assert mspd(_pose(t=(1, 0, 10)), _pose(), K, CUBE) == pytest.approx(100 / 9)
    points = np.array([[0.0, 0, 0]])
    assert mspd(_pose(t=(1, 0, 10)), _pose(), K, points) == pytest.approx(10.0)
    # Along the optical axis a centred point does not move in the image.
    assert mspd(_pose(t=(0, 0, 20)), _pose(), K, points) == pytest.approx(0.0)


def test_symmetry_transforms_of_models_info(tmp_path):
    flip = [-1, 0, 0, 2, 0, -1, 0, 4, 0, 0, 1, 0, 0, 0, 0, 1]
    discrete = symmetry_transforms({"symmetries_discrete": [flip]})
    assert discrete.shape == (2, 4, 4) and np.array_equal(discrete[0], np.eye(4))
    assert np.allclose(discrete[1][:3, 3], [2, 4, 0])
    # A continuous symmetry about the z axis through (1, 0, 0): ceil(pi / 0.01) = 315 turns,
    # each keeping the axis's points in place, identity first.
    cont = symmetry_transforms({"symmetries_continuous": [{"axis": [0, 0, 1],
                                                           "offset": [1, 0, 0]}]})
    assert cont.shape == (315, 4, 4) and np.allclose(cont[0], np.eye(4))
    on_axis = np.array([1.0, 0, 5, 1])
    assert np.allclose(cont @ on_axis, on_axis)
    both = symmetry_transforms({"symmetries_discrete": [flip],
                                "symmetries_continuous": [{"axis": [0, 0, 1],
                                                           "offset": [0, 0, 0]}]})
    assert both.shape == (630, 4, 4)
    assert json.dumps(MSSD_THRESHOLDS[:2]) == "[0.05, 0.1]" and MSPD_THRESHOLDS[-1] == 50


def test_greedy_matching_takes_estimates_by_score_and_each_truth_once():
    errors = np.array([[0.1, 0.3], [0.05, 0.4]])  # estimates x ground truths
    scores = np.array([0.9, 0.5])
    # The better-scored estimate takes truth 0 although the other is closer to it; the other
    # is then 0.4 from truth 1, over the threshold.
    assert matched_count(errors, scores, 0.2, max_estimates=2) == 1
    assert matched_count(errors, scores, 0.5, max_estimates=2) == 2
    assert matched_count(errors, scores, 0.5, max_estimates=1) == 1  # only the best counts
    assert matched_count(errors, np.array([0.1, 0.9]), 0.2, 2) == 1
    assert matched_count(np.zeros((1, 0)), np.array([1.0]), 0.5, 1) == 0
    # Recall averaged over thresholds, the targets that no group reaches missed.
    groups = [(errors, scores, 2)]
    assert average_recall(groups, (0.2, 0.5), targets=2) == pytest.approx(0.75)
    assert average_recall(groups, (0.2, 0.5), targets=4) == pytest.approx(0.375)
    assert average_recall([], (0.2,), targets=0) == 0.0
