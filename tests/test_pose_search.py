"""The pose search's moves, local search and placement, against known answers."""

import cv2
import numpy as np

from rgb2cad.geometry.pose_search import (
    local_search,
    moved_pose,
    place_on_mask,
    place_views_on_mask,
    turned_about,
)
from rgb2cad.geometry.silhouette import silhouette_cells
from rgb2cad.geometry.viewpoint import geodesic_distance, look_at_pose
from rgb2cad.pipeline.render.builtin_objects import builtin_mesh


def _pose(seed: int = 0) -> np.ndarray:
    return look_at_pose(np.array([0.1, -0.2, 0.3]), 3.0, 0.7 + seed, 0.4, 0.1, "z")


def test_a_turn_about_the_centre_keeps_the_centre_and_composes_the_rotation():
    pose, centre = _pose(), np.array([0.1, -0.2, 0.3])
    turn = cv2.Rodrigues(np.array([0.0, 0.3, 0.0]))[0]
    turned = turned_about(pose, centre, turn)
    np.testing.assert_allclose(turned[:3, :3] @ centre + turned[:3, 3],
                               pose[:3, :3] @ centre + pose[:3, 3], atol=1e-12)
    np.testing.assert_allclose(turned[:3, :3], turn @ pose[:3, :3], atol=1e-12)
    assert abs(geodesic_distance(turned[:3, :3], pose[:3, :3]) - 0.3) < 1e-9


def test_the_moves_shift_along_the_camera_axes_and_the_ray():
    pose, centre = _pose(), np.array([0.1, -0.2, 0.3])
    depth = (pose[:3, :3] @ centre + pose[:3, 3])[2]
    np.testing.assert_allclose(moved_pose(pose, centre, 3, 0.0, 0.1)[:3, 3] - pose[:3, 3],
                               [0.1 * depth, 0, 0], atol=1e-12)
    np.testing.assert_allclose(moved_pose(pose, centre, 4, 0.0, -0.1)[:3, 3] - pose[:3, 3],
                               [0, -0.1 * depth, 0], atol=1e-12)
    np.testing.assert_allclose(moved_pose(pose, centre, 5, 0.0, 0.1)[:3, 3],
                               1.1 * pose[:3, 3], atol=1e-12)


def test_the_turns_are_about_the_camera_axes_through_the_centre():
    pose, centre = _pose(), np.array([0.1, -0.2, 0.3])
    for move in range(3):
        for angle in (0.3, -1.2):
            expected = turned_about(pose, centre, cv2.Rodrigues(np.eye(3)[move] * angle)[0])
            np.testing.assert_allclose(moved_pose(pose, centre, move, angle, 0.5), expected,
                                       atol=1e-12)


def test_local_search_climbs_to_the_best_pose_from_20_degrees_away():
    target, centre = _pose(), np.array([0.1, -0.2, 0.3])
    depth = target[2, 3]

    def score(pose):
        return -(geodesic_distance(pose[:3, :3], target[:3, :3])
                 + np.linalg.norm(pose[:3, 3] - target[:3, 3]) / depth)

    start = turned_about(target, centre, cv2.Rodrigues(np.radians([12.0, -10.0, 11.0]))[0])
    start[:3, 3] += [0.05, -0.04, 0.2]
    pose, value, used = local_search(score, start, centre, evaluations=400)
    assert geodesic_distance(start[:3, :3], target[:3, :3]) > np.radians(19)
    assert geodesic_distance(pose[:3, :3], target[:3, :3]) < np.radians(1.5)
    assert np.linalg.norm(pose[:3, 3] - target[:3, 3]) < 0.02 * depth
    assert used <= 400 and value == score(pose)
    # A start whose score is known is not scored again, and the search ends where it did.
    calls = []
    again = local_search(lambda p: calls.append(1) or score(p), start, centre, 400,
                         start_score=score(start))
    assert np.array_equal(again[0], pose) and again[1:] == (value, used)
    assert len(calls) < used - 1  # the moves back to poses just left are not scored


def test_local_search_stops_at_its_budget():
    calls = []

    def score(pose):
        calls.append(1)
        return 0.0

    local_search(score, _pose(), np.zeros(3), evaluations=7)
    assert len(calls) == 7


def _seen(name: str, shift: tuple[float, float, float] = (0.0, 0.0, 0.0)):
    """A built-in mesh (vertices, faces), its box centre, K of a 256 px image, a pose of it
    (shifted in the camera) and its silhouette's cells on a 16 x 16 grid."""
    mesh = builtin_mesh(name)
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    K = np.array([[300.0, 0, 127.5], [0, 300.0, 127.5], [0, 0, 1]])
    true_pose = look_at_pose(centre, 3.0, 0.5, 0.3, 0.0, "z")
    true_pose[:3, 3] += shift
    return vertices, faces, centre, K, true_pose, silhouette_cells(vertices, faces, K,
                                                                   true_pose, 256, 16)


def test_placement_on_the_silhouette_of_the_true_pose_finds_its_translation():
    # Off the optical axis.
    vertices, faces, centre, K, true_pose, mask = _seen("chair", (0.2, -0.1, 0.0))
    pose = place_on_mask(vertices, faces, true_pose[:3, :3], centre, K, 256, mask, 10.0)
    np.testing.assert_allclose(pose[:3, :3], true_pose[:3, :3])
    # Centroid and area on a 16 x 16 grid: a few per cent of the distance.
    assert np.linalg.norm(pose[:3, 3] - true_pose[:3, 3]) < 0.05 * np.linalg.norm(true_pose[:3, 3])
    assert place_on_mask(vertices, faces, true_pose[:3, :3], centre, K, 256,
                         np.zeros((16, 16)), 10.0) is None


def _placed_by_numpy(vertices, faces, rotation, centre, K, size, mask, reference_depth):
    """The placement as numpy would do it: the silhouette's cells summed at each depth."""
    cells = mask.shape[0]
    mass = float(mask.sum())
    rows, cols = np.mgrid[:cells, :cells]
    u = ((cols * mask).sum() / mass + 0.5) * (size / cells) - 0.5
    v = ((rows * mask).sum() / mass + 0.5) * (size / cells) - 0.5
    ray = np.linalg.solve(K, np.array([u, v, 1.0]))
    ray = ray / ray[2]
    pose, depth = np.eye(4), reference_depth
    pose[:3, :3] = rotation
    pose[:3, 3] = ray * depth - rotation @ centre
    for _ in range(2):
        depth = depth * np.sqrt(silhouette_cells(vertices, faces, K, pose, size, cells).sum()
                                / mass)
        pose[:3, 3] = ray * depth - rotation @ centre
    return pose


def test_placing_many_views_at_once_gives_each_the_pose_numpy_would_bit_for_bit():
    vertices, faces, centre, K, _, mask = _seen("mug")
    rotations = np.stack([look_at_pose(centre, 3.0, a, e, 0.2, "z")[:3, :3]
                          for a in (0.0, 1.0, 2.5) for e in (-0.4, 0.6)])
    placed = place_views_on_mask(vertices, faces, rotations, centre, K, 256, mask, 10.0)
    assert len(placed) == len(rotations)
    for rotation, pose in zip(rotations, placed, strict=True):
        expected = _placed_by_numpy(vertices, faces, rotation, centre, K, 256, mask, 10.0)
        assert np.array_equal(pose, expected)
        assert np.array_equal(pose, place_on_mask(vertices, faces, rotation, centre, K, 256,
                                                  mask, 10.0))
    # An empty silhouette (the mesh behind the camera at the reference depth) is not placed.
    assert place_views_on_mask(vertices, faces, rotations[:2], centre, K, 256, mask,
                               -10.0) == [None, None]


def test_distinct_candidates_skip_near_copies_and_keep_the_order():
    from rgb2cad.pipeline.estimate.search import Candidate, distinct_candidates

    def posed(deg: float, x: float = 0.0) -> Candidate:
        pose = np.eye(4)
        pose[:3, :3] = cv2.Rodrigues(np.array([0.0, np.radians(deg), 0.0]))[0]
        pose[:3, 3] = (x, 0.0, 2.0)
        return Candidate(pose, 1.0)

    # 5 degrees from the first is a copy; 15 degrees, or 0.2 (10% of the depth) across, is not.
    cands = [posed(0), posed(5), posed(15), posed(0, x=0.2), posed(30)]
    kept = distinct_candidates(cands, 3)
    assert [next(i for i, c in enumerate(cands) if c is k) for k in kept] == [0, 2, 3]
    assert len(distinct_candidates(cands, 10)) == 4


def _every_move_scored(score, cam_from_obj, centre_obj, evaluations):
    """The pattern search as it was before it skipped the moves whose score it knew (the
    default steps): the reference."""
    angle, shift, min_angle = np.radians(10.0), 0.02, np.radians(1.0)
    best, used = float(score(cam_from_obj)), 1
    while used < evaluations and angle >= min_angle:
        gained = False
        for move in range(6):
            for sign in (1.0, -1.0):
                if used >= evaluations:
                    break
                candidate = moved_pose(cam_from_obj, centre_obj, move, sign * angle,
                                       sign * shift)
                value = float(score(candidate))
                used += 1
                if value > best:
                    best, cam_from_obj, gained = value, candidate, True
        if not gained:
            angle, shift = angle / 2, shift / 2
    return cam_from_obj, best, used


def _recording(score, poses: list):
    def recorded(pose):
        poses.append(pose)
        return score(pose)
    return recorded


def test_local_search_skips_the_moves_whose_score_it_knows_and_ends_where_scoring_them_does():
    target, centre = _pose(), np.array([0.1, -0.2, 0.3])
    rng = np.random.default_rng(4)
    for _ in range(5):
        weights = rng.uniform(0.5, 2.0, size=2)

        def score(pose, weights=weights):
            return -(weights[0] * geodesic_distance(pose[:3, :3], target[:3, :3])
                     + weights[1] * np.linalg.norm(pose[:3, 3] - target[:3, 3]))

        start = turned_about(target, centre, cv2.Rodrigues(rng.normal(0.0, 0.2, 3))[0])
        start[:3, 3] += rng.normal(0.0, 0.05, 3)
        for evaluations in (30, 150):
            scored, every = [], []
            pose, value, used = local_search(_recording(score, scored), start, centre,
                                             evaluations)
            reference = _every_move_scored(_recording(score, every), start, centre,
                                           evaluations)
            assert np.array_equal(pose, reference[0]) and (value, used) == reference[1:]
            assert len(every) == used and len(scored) < used
            # What it skipped, the reference scored at a pose it had scored before.
            repeats = sum(any(np.allclose(p, q, rtol=0.0, atol=1e-9) for q in every[:i])
                          for i, p in enumerate(every))
            assert repeats >= used - len(scored)
