"""The compiled loops (geometry.raster_kernels, geometry.edge_kernels) against answers
worked by hand."""

import cv2
import numpy as np

from rgb2cad.geometry.edge_kernels import edge_samples, evidence_sum
from rgb2cad.geometry.raster_kernels import (
    bounding_sphere,
    fill_mesh,
    in_front,
    min_depth,
    project_vertices,
    z_buffer_mesh,
)


def fill_triangles(triangles: np.ndarray, mask: np.ndarray, grow: float) -> None:
    """fill_mesh of separate triangles (F, 3, 2), all in front of the camera."""
    uv = np.ascontiguousarray(triangles.reshape(-1, 2), dtype=np.float64)
    fill_mesh(uv, np.ones(len(uv)), np.arange(len(uv)).reshape(-1, 3), mask, grow)


def test_a_triangle_marks_the_pixels_within_half_a_pixel_of_it():
    # The right triangle (2, 2), (8, 2), (2, 8): inside are x >= 2, y >= 2, x + y <= 10.
    # Grown by 0.5: x >= 1.5, y >= 1.5 and (x + y - 10) / sqrt(2) < 0.5.
    tri = np.array([[[2.0, 2.0], [8.0, 2.0], [2.0, 8.0]]])
    for corners in (tri, tri[:, ::-1].copy()):  # either winding
        mask = np.zeros((12, 12), np.uint8)
        fill_triangles(corners, mask, 0.5)
        y, x = np.mgrid[:12, :12]
        expected = (x >= 1.5) & (y >= 1.5) & ((x + y - 10) / np.sqrt(2) < 0.5)
        assert np.array_equal(mask.astype(bool), expected)
    mask = np.zeros((12, 12), np.uint8)
    fill_triangles(tri, mask, 0.0)  # strictly inside
    assert np.array_equal(mask.astype(bool), (x > 2) & (y > 2) & (x + y < 10))


def test_a_triangle_off_the_image_or_degenerate_marks_only_what_lies_on_it():
    mask = np.zeros((8, 8), np.uint8)
    fill_triangles(np.array([[[-9.0, -9.0], [-5.0, -9.0], [-9.0, -5.0]]]), mask, 0.5)
    fill_triangles(np.array([[[np.inf, 0.0], [1.0, 1.0], [0.0, 1.0]]]), mask, 0.5)
    assert mask.sum() == 0
    fill_triangles(np.array([[[3.0, 3.0], [3.0, 3.0], [3.0, 3.0]]]), mask, 0.5)
    assert mask.sum() == 1 and mask[3, 3] == 1


def test_the_z_buffer_of_a_slanted_plane_interpolates_depth_as_one_over_z():
    # A plane z = 2 + x_cam through f = 10, c = 4.5 on a 10 px image: at pixel u the ray
    # x = (u - 4.5) / 10 z meets it where z = 2 / (1 - (u - 4.5) / 10); its edge x = 1
    # (z = 3) projects to u = 7.83.
    K = np.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
    v = np.array([[-1.0, -1, 1], [1, -1, 3], [1, 1, 3], [-1, 1, 1]])  # z = 2 + x
    uv, z = project_vertices(v, K, np.eye(4))
    depth = np.zeros((10, 10))
    z_buffer_mesh(uv, z, np.array([[0, 1, 2], [0, 2, 3]]), depth)
    u = np.arange(8)
    np.testing.assert_allclose(depth[5, :8], 2.0 / (1.0 - (u - 4.5) / 10.0))
    assert (depth[:, 8:] == 0).all()
    assert min_depth(v, np.eye(4)) == 1.0


def test_in_front_is_the_least_depth_above_near_with_or_without_the_points():
    """in_front tells what min_depth does, whether its sphere decides (the points far in
    front, or behind) or the points must (the sphere across the near plane)."""
    rng = np.random.default_rng(5)
    points = rng.normal(size=(500, 3)) * [1.0, 2.0, 0.5] + [0.3, -0.2, 0.1]
    sphere = bounding_sphere(points)
    assert (np.linalg.norm(points - sphere[:3], axis=1) <= sphere[3]).all()
    told = set()
    for depth in (-5.0, 0.5, 1.0, 1.5, 2.0, 2.2, 3.0, 50.0):
        for _ in range(20):
            pose = np.eye(4)
            pose[:3, :3] = cv2.Rodrigues(rng.normal(size=3))[0]
            pose[:3, 3] = [rng.normal(), rng.normal(), depth]
            expected = min_depth(points, pose) > 1e-9
            told.add(expected)
            assert in_front(points, sphere, pose, 1e-9) == expected
    assert told == {True, False}
    # Exactly at the plane, a point counts as behind it, as min_depth's test has it.
    on_plane = np.array([[0.0, 0.0, 1e-9], [0.0, 0.0, 5.0]])
    assert not in_front(on_plane, bounding_sphere(on_plane), np.eye(4), 1e-9)
    assert in_front(np.zeros((0, 3)), bounding_sphere(np.zeros((0, 3))), np.eye(4), 1e-9)


def test_a_square_seen_face_on_gives_its_outline_sampled_every_step():
    # A square of side 2 at z = 5 facing the camera (f = 50, c = 49.5): its four contour
    # edges project to 20 px sides, sampled every 2 px: 10 points a side, at the middles
    # of equal parts, each with its side's direction.
    v = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    ends = np.stack([v, np.roll(v, -1, axis=0)], axis=1)  # (4, 2, 3)
    # One face, towards us; (3, F): one row a coordinate.
    normals, centres = np.array([[0.0], [0.0], [-1.0]]), np.zeros((3, 1))
    K = np.array([[50.0, 0, 49.5], [0, 50.0, 49.5], [0, 0, 1]])
    pose = np.eye(4)
    pose[2, 3] = 5.0
    raster = np.diag([0.25, 0.25, 1.0])
    raster[:2, 2] = -0.375  # 100 px -> 25 px, pixel centres kept
    uv, direction, points, contour = edge_samples(
        ends, np.array([[0, -1]] * 4), np.zeros(4, bool), normals, centres, K, pose, 2.0,
        np.zeros((25, 25)), raster, 0.01)
    assert len(uv) == 40 and contour.all()
    np.testing.assert_allclose(uv[:10, 1], 39.5)  # the first side, y = -1
    np.testing.assert_allclose(uv[:10, 0], 39.5 + 2.0 * (np.arange(10) + 0.5))
    np.testing.assert_allclose(direction[:10], [[1.0, 0.0]] * 10)
    np.testing.assert_allclose(points[:, 2], 5.0)
    # Behind a nearer occluder everywhere, nothing shows.
    hidden = edge_samples(ends, np.array([[0, -1]] * 4), np.zeros(4, bool), normals, centres,
                          K, pose, 2.0, np.full((25, 25), 1.0), raster, 0.01)
    assert len(hidden[0]) == 0


def test_the_evidence_sum_is_the_log_likelihood_ratio_of_the_points_agreement():
    from rgb2cad.geometry.edges import edge_log_likelihood_ratio

    rng = np.random.default_rng(0)
    closeness, chance = rng.uniform(size=(20, 30)), rng.uniform(0, 0.9, (20, 30))
    angle = rng.uniform(0, 2 * np.pi, (20, 30))
    gradient = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    uv = rng.uniform(-3, 33, (50, 2))  # some off the image
    turn = rng.uniform(0, 2 * np.pi, 50)
    direction = np.stack([np.cos(turn), np.sin(turn)], axis=1)
    contour = rng.uniform(size=50) < 0.5
    pixel = np.round(uv).astype(int)
    on = (pixel >= 0).all(axis=1) & (pixel[:, 0] < 30) & (pixel[:, 1] < 20)
    agree, c = np.zeros(50), np.full(50, 0.1)
    px, py = pixel[on, 0], pixel[on, 1]
    normal = np.stack([-direction[on, 1], direction[on, 0]], axis=1)
    agree[on] = closeness[py, px] * np.abs((gradient[py, px] * normal).sum(axis=1))
    c[on] = chance[py, px]
    expected = edge_log_likelihood_ratio(agree, c, contour, 0.9, 0.5)
    found = evidence_sum(uv, direction, contour, closeness, gradient, chance, 0.9, 0.5)
    assert abs(found - expected) < 1e-9 * abs(expected)


def test_the_soft_iou_of_a_coverage_and_the_nearest_rotation_against_their_definitions():
    from rgb2cad.geometry.edge_kernels import nearest_rotation
    from rgb2cad.geometry.silhouette import cell_coverage, soft_iou

    def coverage_iou(mask, cells):
        return soft_iou(cell_coverage(mask, cells.shape[0]), cells)

    mask = np.zeros((8, 8), bool)
    mask[:4, :4] = True  # covers cell (0, 0) of a 2 x 2 grid, and half of nothing else
    mask[4:6, 4:8] = True  # half of cell (1, 1)
    cells = np.array([[1.0, 0.0], [0.5, 0.5]])
    # min: 1 + 0 + 0 + 0.5 = 1.5; max: 1 + 0 + 0.5 + 0.5 = 2.
    assert coverage_iou(mask, cells) == 1.5 / 2.0
    assert coverage_iou(np.zeros((8, 8), bool), np.zeros((2, 2))) == 0.0
    import cv2

    rotations = np.stack([cv2.Rodrigues(np.array([0.0, 0.0, a]))[0] for a in (0.0, 0.5, 1.0)])
    target = cv2.Rodrigues(np.array([0.0, 0.0, 0.9]))[0]
    assert nearest_rotation(target, rotations, np.ones(3, bool)) == 2
    assert nearest_rotation(target, rotations, np.array([True, True, False])) == 1
    assert nearest_rotation(target, rotations, np.zeros(3, bool)) == -1


def test_the_compiled_pose_refinement_recovers_a_pose_exactly_and_agrees_with_opencv():
    """edge_kernels.refine_pose (edge ICP's least squares) from a pose 3 degrees and 2 cm
    off: exact correspondences give the true pose back; noisy ones the minimum that
    OpenCV's Levenberg-Marquardt finds."""
    from rgb2cad.geometry.edge_kernels import refine_pose

    rng = np.random.default_rng(2)
    K = np.array([[300.0, 0.0, 128.0], [0.0, 310.0, 120.0], [0.0, 0.0, 1.0]])
    points = rng.normal(size=(200, 3)) * 0.1
    true = np.eye(4)
    true[:3, :3] = cv2.Rodrigues(np.array([0.3, -1.2, 0.5]))[0]
    true[:3, 3] = [0.02, -0.01, 1.0]
    start = true.copy()
    start[:3, :3] = cv2.Rodrigues(np.radians([2.0, -2.0, 1.0]))[0] @ true[:3, :3]
    start[:3, 3] += [0.02, 0.01, -0.01]
    seen = points @ true[:3, :3].T + true[:3, 3]
    pixels = (seen @ K.T)[:, :2] / seen[:, 2:]
    assert np.allclose(refine_pose(points, pixels, K, start), true, atol=1e-9)
    noisy = pixels + rng.normal(size=pixels.shape)
    rvec, tvec = cv2.solvePnPRefineLM(points, noisy, K, None,
                                      cv2.Rodrigues(start[:3, :3])[0], start[:3, 3:].copy())
    refined = refine_pose(points, noisy, K, start)
    assert np.allclose(refined[:3, :3], cv2.Rodrigues(rvec)[0], atol=1e-7)
    assert np.allclose(refined[:3, 3], tvec.ravel(), atol=1e-7)


def test_the_fill_returns_the_box_of_what_it_marked_and_block_means_need_no_more():
    """fill_mesh's box (y0, y1, x0, x1) bounds exactly the pixels it set (y0 > y1 for none),
    and block_means within that box equals block_means over the whole raster, bit for bit."""
    from rgb2cad.geometry.raster_kernels import block_means, block_means_in_box

    rng = np.random.default_rng(3)
    for _ in range(40):
        mask = np.zeros((64, 64), np.uint8)
        count = int(rng.integers(1, 6))
        triangles = rng.uniform(-10, 74, (count, 1, 2)) + rng.uniform(-8, 8, (count, 3, 2))
        uv = np.ascontiguousarray(triangles.reshape(-1, 2), dtype=np.float64)
        y0, y1, x0, x1 = fill_mesh(uv, np.ones(len(uv)), np.arange(len(uv)).reshape(-1, 3),
                                   mask, 0.5)
        rows, cols = np.nonzero(mask)
        if len(rows) == 0:
            assert y0 > y1 and x0 > x1
        else:
            assert (y0, y1, x0, x1) == (rows.min(), rows.max(), cols.min(), cols.max())
        assert np.array_equal(block_means_in_box(mask, 8, y0, y1, x0, x1),
                              block_means(mask, 8))
    assert fill_mesh(np.zeros((3, 2)), np.zeros(3), np.array([[0, 1, 2]]),
                     np.zeros((4, 4), np.uint8), 0.5) == (4, -1, 4, -1)  # behind the camera
