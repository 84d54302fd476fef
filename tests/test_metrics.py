"""Metrics against hand-computed values; PnP recovers a known pose."""

import numpy as np
import pytest

from rgb2cad.geometry.camera import intrinsics_from_fov, project
from rgb2cad.geometry.metrics import FAILED, angle_difference, pose_errors, summarize
from rgb2cad.geometry.pnp import solve_pnp_ransac
from rgb2cad.geometry.viewpoint import look_at_pose, rotation_from_angles


def test_angle_difference_wraps_around():
    assert angle_difference(0.1, 2 * np.pi - 0.1) == pytest.approx(0.2)
    assert angle_difference(-np.pi + 0.05, np.pi - 0.05) == pytest.approx(0.1)
    assert angle_difference(0.0, np.pi) == pytest.approx(np.pi)
    assert angle_difference(3.0, 3.0 + 4 * np.pi) == pytest.approx(0.0, abs=1e-12)


def test_pose_errors_hand_computed():
    gt = rotation_from_angles(0.3, 0.2, 0.1)
    est = rotation_from_angles(0.3 + 0.5, 0.2, 0.1)  # azimuth off by 0.5 only
    e = pose_errors(est, gt)
    assert e["azimuth"] == pytest.approx(0.5)
    assert e["elevation"] == pytest.approx(0.0, abs=1e-9)
    assert e["inplane"] == pytest.approx(0.0, abs=1e-9)
    # A pure azimuth change of 0.5 about the up axis is a rotation by 0.5: geodesic 0.5.
    assert e["geodesic"] == pytest.approx(0.5)


def test_summary_hand_computed():
    small = {"geodesic": 0.1, "azimuth": 0.1, "elevation": 0.6, "inplane": 0.0}
    big = {"geodesic": 1.0, "azimuth": 2.0, "elevation": 0.1, "inplane": 0.2}
    s = summarize([small, big, FAILED])
    assert s["n"] == 3
    assert s["acc_pi6"] == pytest.approx(1 / 3)  # pi/6 = 0.5236
    assert s["az_acc"] == pytest.approx(1 / 3) and s["el_acc"] == pytest.approx(1 / 3)
    assert s["pl_acc"] == pytest.approx(2 / 3)
    assert s["med_err"] == pytest.approx(1.0)


@pytest.mark.parametrize("local_optimisation", [False, True])
def test_pnp_recovers_a_known_pose(local_optimisation):
    rng = np.random.default_rng(0)
    K = intrinsics_from_fov(640, 60.0)
    K[1, 2] = 239.5
    pose = look_at_pose(np.array([0.1, 0.0, 0.2]), 2.5, 0.7, 0.3, 0.4)
    points = rng.uniform(-0.3, 0.3, (60, 3))
    pixels = project(K, pose, points)
    pixels[:15] = rng.uniform(0, 480, (15, 2))  # a quarter are outliers
    result = solve_pnp_ransac(points, pixels, K, threshold_px=2.0,
                              local_optimisation=local_optimisation)
    assert result.ok and len(result.inliers) >= 45
    np.testing.assert_allclose(result.cam_from_obj, pose, atol=1e-6)


def test_pnp_with_too_few_matches_is_not_ok():
    result = solve_pnp_ransac(np.zeros((3, 3)), np.zeros((3, 2)), np.eye(3), 1.0)
    assert not result.ok and "3 matches" in result.reason


def test_symmetric_error_forgives_a_models_symmetry_only():
    from rgb2cad.geometry.metrics import symmetry_rotations

    half_turn_z = [-1, 0, 0, 5.0, 0, -1, 0, -2.0, 0, 0, 1, 0.0, 0, 0, 0, 1]  # BOP 4x4, mm
    syms = symmetry_rotations([half_turn_z])
    assert syms.shape == (2, 3, 3) and np.allclose(syms[0], np.eye(3))
    gt = rotation_from_angles(0.3, 0.2, 0.1)
    flipped = gt @ syms[1]
    e = pose_errors(flipped, gt, symmetries=syms)
    assert e["geodesic"] == pytest.approx(np.pi) and e["geodesic_sym"] == pytest.approx(0.0,
                                                                                   abs=1e-9)
    other = gt @ rotation_from_angles(0.0, 0.0, 0.4)  # not a symmetry: no smaller error
    e = pose_errors(other, gt, symmetries=syms)
    assert e["geodesic_sym"] == pytest.approx(e["geodesic"])
    # A continuous symmetry about z, sampled every 10 degrees: within 5 degrees of any turn.
    spun = symmetry_rotations(continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
    assert len(spun) == 36
    turn = np.array([[np.cos(1.0), -np.sin(1.0), 0], [np.sin(1.0), np.cos(1.0), 0], [0, 0, 1]])
    e = pose_errors(gt @ turn, gt, symmetries=spun)
    assert e["geodesic"] == pytest.approx(1.0) and e["geodesic_sym"] <= np.radians(5.0)
    assert summarize([e])["acc_pi6_sym"] == 1.0 and FAILED["geodesic_sym"] == np.pi
