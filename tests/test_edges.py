"""Model edges against photo edges, on a cube with known answers."""

import numpy as np
import trimesh
from drawing import flat_shaded

from rgb2cad.geometry.edges import (
    EdgeField,
    align_edges,
    chance_agreement,
    edge_agreement,
    edge_evidence,
    edge_log_likelihood_ratio,
    mesh_edges,
    photo_edge_field,
    visible_edge_samples,
)
from rgb2cad.geometry.viewpoint import geodesic_distances

K = np.array([[200.0, 0, 63.5], [0, 200.0, 63.5], [0, 0, 1]])


def _cube():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return np.asarray(box.vertices), np.asarray(box.faces)


def _pose(z: float, x: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, 0.0, z)
    return pose


def test_a_cube_has_12_creases_among_its_18_edges():
    edges = mesh_edges(*_cube())
    assert len(edges.ends) == 18 and edges.crease.sum() == 12
    assert (edges.faces >= 0).all()


def test_seen_head_on_only_the_front_square_is_drawn():
    # Front face at z = 4.5, half side 0.5: u, v = 63.5 +- 200 x 0.5 / 4.5 = 63.5 +- 22.2.
    edges = mesh_edges(*_cube())
    uv, direction = visible_edge_samples(edges, K, _pose(5.0), 128, 0.05)
    assert len(uv) > 80  # 4 sides of 44 px, a point every 2 px
    half = 200 * 0.5 / 4.5
    off = np.abs(uv - 63.5)
    on_square = np.isclose(off.max(axis=1), half, atol=1e-6) & (off.min(axis=1) <= half + 1e-6)
    assert on_square.all()
    # Directions run along the square's sides: axis-aligned.
    assert np.allclose(np.abs(direction).max(axis=1), 1.0)


def _photo_of(vertices, faces, pose) -> np.ndarray:
    return flat_shaded(vertices, faces, pose, K)


def test_the_true_pose_agrees_and_a_shifted_one_does_not():
    vertices, faces = _cube()
    true = _pose(4.0) @ np.block([[trimesh.transformations.rotation_matrix(
        0.5, (1, 1, 0))[:3, :3], np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])
    field = photo_edge_field(_photo_of(vertices, faces, true))
    edges = mesh_edges(vertices, faces)
    at_truth = edge_agreement(field, edges, K, true, 0.05)
    shifted = true.copy()
    shifted[:2, 3] += 0.15  # 7.5 px right and down: no edge keeps its place
    assert at_truth > 0.7
    assert edge_agreement(field, edges, K, shifted, 0.05) < 0.5 * at_truth
    blank = photo_edge_field(np.zeros((128, 128, 3), np.uint8))
    assert edge_agreement(blank, edges, K, true, 0.05) == 0.0


def test_edge_icp_brings_a_pose_off_by_7_degrees_and_8_px_back():
    vertices, faces = _cube()
    true = _pose(4.0)
    true[:3, :3] = trimesh.transformations.rotation_matrix(0.5, (1, 1, 0))[:3, :3]
    field = photo_edge_field(_photo_of(vertices, faces, true))
    edges = mesh_edges(vertices, faces)
    start = true.copy()
    start[:3, :3] = trimesh.transformations.rotation_matrix(0.12, (0, 1, 0.3))[:3, :3] \
        @ true[:3, :3]
    start[:2, 3] += 0.08
    aligned = align_edges(field, edges, K, start, 0.05, iterations=10)
    before = geodesic_distances(true[:3, :3], start[None, :3, :3])[0]
    after = geodesic_distances(true[:3, :3], aligned[None, :3, :3])[0]
    assert np.degrees(before) > 6.5 and np.degrees(after) < 0.6 * np.degrees(before)
    assert np.abs(aligned[:2, 3] - true[:2, 3]).max() < 0.02  # under 1 px across the view
    assert edge_agreement(field, edges, K, aligned, 0.05) > 0.9 * edge_agreement(
        field, edges, K, true, 0.05)


def _numpy_align_edges(field, edges, K, cam_from_obj, depth_tolerance, iterations,
                       start_px=12.0, end_px=3.0, min_cos=0.7):
    """Edge ICP in numpy, as align_edges was before it was compiled: the reference."""
    from rgb2cad.geometry.edge_kernels import refine_pose

    size = field.distance.shape[0]
    pose = cam_from_obj.copy()
    for k in range(iterations):
        radius = start_px * (end_px / start_px) ** (k / max(iterations - 1, 1))
        uv, direction, points = visible_edge_samples(edges, K, pose, size, depth_tolerance,
                                                     with_points=True)
        pixel = np.round(uv).astype(np.int64)
        inside = ((pixel >= 0).all(axis=1) & (pixel[:, 0] < field.distance.shape[1])
                  & (pixel[:, 1] < size))
        px, py = pixel[inside, 0], pixel[inside, 1]
        d, g, near = field.distance[py, px], field.gradient[py, px], field.nearest[py, px]
        uv, points, direction = uv[inside], points[inside], direction[inside]
        normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
        keep = (d <= radius) & (np.abs((g * normal).sum(axis=1)) >= min_cos)
        if keep.sum() < 6:
            break
        offset = ((near[keep] - uv[keep]) * normal[keep]).sum(axis=1, keepdims=True)
        target = uv[keep] + offset * normal[keep]
        obj = (points[keep] - pose[:3, 3]) @ pose[:3, :3]
        new = refine_pose(np.ascontiguousarray(obj), np.ascontiguousarray(target), K, pose)
        if not np.isfinite(new).all() or new[2, 3] <= 0:
            break
        pose = new
    return pose


def test_the_compiled_edge_icp_moves_as_the_numpy_one_does():
    vertices, faces = _cube()
    true = _turned_cube_pose()
    field = photo_edge_field(_photo_of(vertices, faces, true))
    edges = mesh_edges(vertices, faces)
    rng = np.random.default_rng(5)
    for _ in range(6):
        start = true.copy()
        start[:3, :3] = trimesh.transformations.rotation_matrix(
            rng.normal(0.0, 0.1), rng.normal(size=3))[:3, :3] @ true[:3, :3]
        start[:3, 3] += rng.normal(0.0, [0.06, 0.06, 0.2])
        for iterations in (1, 8):
            compiled = align_edges(field, edges, K, start, 0.05, iterations)
            reference = _numpy_align_edges(field, edges, K, start, 0.05, iterations)
            # The same pairs and steps; the sums' order differs, by rounding only.
            np.testing.assert_allclose(compiled, reference, atol=1e-6)
        assert not np.allclose(compiled, start, atol=1e-3)
    behind = _pose(-4.0)
    assert np.array_equal(align_edges(field, edges, K, behind, 0.05), behind)


def _turned_cube_pose() -> np.ndarray:
    pose = _pose(4.0)
    pose[:3, :3] = trimesh.transformations.rotation_matrix(0.5, (1, 1, 0))[:3, :3]
    return pose


def test_contour_points_are_told_from_crease_points():
    edges = mesh_edges(*_cube())
    uv, _, contour = visible_edge_samples(edges, K, _pose(5.0), 128, 0.05, with_contour=True)
    assert len(contour) == len(uv) and contour.all()  # head on: the square is the outline
    turned = _turned_cube_pose()
    uv, _, contour = visible_edge_samples(edges, K, turned, 128, 0.05, with_contour=True)
    assert np.allclose(uv, visible_edge_samples(edges, K, turned, 128, 0.05)[0])
    assert contour.any() and not contour.all()  # three faces seen meet at creases


def test_chance_agreement_is_0_without_edges_and_2_over_pi_on_them():
    blank = photo_edge_field(np.zeros((32, 32, 3), np.uint8))
    assert np.allclose(chance_agreement(blank, 2.0), 0.0)
    everywhere = EdgeField(np.zeros((32, 32), np.float32), np.zeros((32, 32, 2)),
                           np.zeros((32, 32, 2)))
    assert np.allclose(chance_agreement(everywhere, 2.0), 2 / np.pi)
    # Kept by the field per tau: each scorer of a photo asks for it again.
    assert chance_agreement(everywhere, 2.0) is chance_agreement(everywhere, 2.0)
    assert not np.array_equal(chance_agreement(blank, 2.0), chance_agreement(everywhere, 2.0))


def test_log_likelihood_ratio_rewards_weak_creases_that_show():
    assert np.isclose(edge_log_likelihood_ratio(np.array([1.0]), np.array([0.1]),
                                                np.array([True])), np.log(0.9 / 0.1))
    assert np.isclose(edge_log_likelihood_ratio(np.array([0.0]), np.array([0.1]),
                                                np.array([False])), np.log(0.5 / 0.9))
    # Pose A shows the outline and 50 weak creases of which half show; pose B hides them.
    chance = np.full(150, 0.1)
    a = np.r_[np.ones(100), np.ones(25), np.zeros(25)]
    contour = np.r_[np.ones(100, bool), np.zeros(50, bool)]
    b = np.ones(100)
    assert a.mean() < b.mean()  # the mean agreement prefers B
    assert edge_log_likelihood_ratio(a, chance, contour) \
        > edge_log_likelihood_ratio(b, chance[:100], contour[:100])


def test_the_true_pose_is_evidence_and_a_shifted_one_is_not():
    vertices, faces = _cube()
    true = _turned_cube_pose()
    field = photo_edge_field(_photo_of(vertices, faces, true))
    edges = mesh_edges(vertices, faces)
    chance = chance_agreement(field, 2.0)
    shifted = true.copy()
    shifted[:2, 3] += 0.15
    at_truth = edge_evidence(field, edges, K, true, 0.05, 2.0, chance, 100.0)
    assert at_truth > 0 > edge_evidence(field, edges, K, shifted, 0.05, 2.0, chance, 100.0)
    assert edge_evidence(field, edges, K, _pose(-4.0), 0.05, 2.0, chance, 100.0) == -np.inf
