"""The silhouette of a model at a pose, on the cell grid, against known answers."""

import numpy as np

from rgb2cad.geometry.silhouette import (
    cell_coverage,
    silhouette_cells,
    silhouette_raster,
    soft_iou,
)


def _square(half: float, z: float):
    """A square of side 2*half facing the camera at depth z (two triangles)."""
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    pose = np.eye(4)
    pose[2, 3] = z
    return v, np.array([[0, 1, 2], [0, 2, 3]]), pose


def test_a_square_covers_the_cells_it_projects_onto():
    # 64 px image, 4 x 4 cells of 16 px, rastered at 32 x 32 (2 px a sample); f = 64, centre
    # 31.5: the square of half side 0.2 at z = 1 spans pixels 31.5 +- 12.8 = [18.7, 44.3]:
    # samples 10..21 have their centres inside, 6 of the 8 of cells 1 and 2 per axis, and
    # only those are marked (none grown beyond the edges, none lost on the diagonal the two
    # triangles share).
    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    v, f, pose = _square(0.2, 1.0)
    cells = silhouette_cells(v, f, K, pose, 64, 4)
    inner = cells[1:3, 1:3]
    assert np.array_equal(inner, np.full((2, 2), (6 / 8) ** 2))
    cells[1:3, 1:3] = 0
    assert cells.max() == 0


def test_a_pose_moved_one_cell_moves_the_silhouette_one_cell():
    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    v, f, pose = _square(0.25, 1.0)
    pose[0, 3] = 0.25  # 16 px to the right
    cells = silhouette_cells(v, f, K, pose, 64, 4)
    assert cells[1:3, 2:4].min() == 1.0 and cells[:, :2].max() == 0.0


def test_behind_the_camera_or_no_mesh_is_empty():
    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    v, f, pose = _square(0.25, -1.0)
    assert silhouette_cells(v, f, K, pose, 64, 4).sum() == 0
    assert silhouette_cells(v, f[:0], K, np.eye(4), 64, 4).sum() == 0


def test_the_raster_is_the_cells_before_pooling():
    # The same square on a 32 x 32 raster of the 64 px image: samples 10..21, pooled 8 x 8
    # into the 4 x 4 cells.
    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    v, f, pose = _square(0.2, 1.0)
    raster = silhouette_raster(v, f, K, pose, 64, 32)
    rows = np.flatnonzero(raster.any(axis=1))
    assert raster.shape == (32, 32) and rows[0] == 10 and rows[-1] == 21
    assert np.array_equal(cell_coverage(raster, 4), silhouette_cells(v, f, K, pose, 64, 4))
    assert cell_coverage(np.ones((8, 8), bool), 2).tolist() == [[1.0, 1.0], [1.0, 1.0]]


def test_soft_iou_known_answers():
    a = np.array([[1.0, 0.0], [0.5, 0.0]])
    b = np.array([[1.0, 1.0], [0.0, 0.0]])
    assert soft_iou(a, a) == 1.0
    assert soft_iou(a, b) == 1.0 / 2.5
    assert soft_iou(np.zeros((2, 2)), np.zeros((2, 2))) == 0.0


def test_a_finely_tessellated_square_covers_what_the_coarse_one_does():
    # The same square as 2 x 40 x 40 triangles, each smaller than a sample: they mark the
    # samples under their centroids, which must give (nearly) the coarse square's coverage.
    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    v, f, pose = _square(0.2, 1.0)
    coarse = silhouette_cells(v, f, K, pose, 64, 4)
    n = 40
    xs = np.linspace(-0.2, 0.2, n + 1)
    grid = np.stack(np.meshgrid(xs, xs, indexing="xy"), -1).reshape(-1, 2)
    verts = np.c_[grid, np.zeros(len(grid))]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    fine = silhouette_cells(verts, faces, K, pose, 64, 4)
    assert np.abs(fine - coarse).max() <= 2 / 8  # at most a row of samples per cell side
    assert fine[1:3, 1:3].min() >= 0.5 and fine[0].max() == 0 and fine[:, 3].max() == 0


def test_overlapping_triangles_leave_no_holes():
    # A closed mesh's front and back faces overlap everywhere: the square twice, once
    # reversed, must cover what it covers once (an even-odd fill would cancel it).
    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    v, f, pose = _square(0.2, 1.0)
    once = silhouette_cells(v, f, K, pose, 64, 4)
    twice = silhouette_cells(v, np.r_[f, f[:, ::-1], [[0, 1, 3]]], K, pose, 64, 4)
    np.testing.assert_allclose(twice, once)


def test_a_decimated_mesh_keeps_the_silhouette_with_fewer_faces():
    import trimesh

    from rgb2cad.pipeline.meshes import decimate

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    small_v, small_f = decimate(v, f, 2000)
    assert len(small_f) <= 2000 < len(f)
    K = np.array([[300.0, 0, 127.5], [0, 300.0, 127.5], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = [0.1, 0.0, 3.0]
    full = silhouette_cells(v, f, K, pose, 256, 16)
    coarse = silhouette_cells(small_v, small_f, K, pose, 256, 16)
    assert soft_iou(full, coarse) > 0.9
    kept_v, kept_f = decimate(v, f, len(f))  # within the limit: unchanged
    assert kept_v is v and kept_f is f


def test_a_closed_mesh_draws_the_same_silhouette_and_depth_from_its_front_faces():
    import trimesh

    from rgb2cad.geometry.depth_raster import depth_map
    from rgb2cad.geometry.silhouette import mesh_winding

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    assert mesh_winding(v, f) == 1 and mesh_winding(v, f[:, ::-1]) == -1
    assert mesh_winding(v, f[1:]) == 0  # a hole: open
    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.05, 2.0]
    for faces, winding in ((f, 1), (f[:, ::-1], -1)):
        # A face grown by half a pixel along its edges' normals reaches a little further at
        # sharp corners: the rim may differ by a pixel or so.
        front = silhouette_raster(v, faces, K, pose, 64, 64, winding)
        every = silhouette_raster(v, faces, K, pose, 64, 64)
        assert (front != every).sum() <= 2 and front.sum() > 500
        # The wrong winding would draw the far side: the depths tell.
        np.testing.assert_array_equal(depth_map(v, faces, K, pose, 64, 64, winding),
                                      depth_map(v, faces, K, pose, 64, 64))


def test_outside_fraction_is_the_share_of_the_silhouette_beyond_the_image():
    """A square of 24 x 24 px centred in a 64 px image is wholly inside (0); moved 26 px to
    the right, its right 6 of 24 columns lie beyond the image (0.25); behind the camera
    none of it is in view (1)."""
    from rgb2cad.geometry.silhouette import outside_fraction

    K = np.array([[64.0, 0, 31.5], [0, 64.0, 31.5], [0, 0, 1]])
    v, f, pose = _square(0.1875, 1.0)  # 24 px a side: pixel centres 20..43
    assert outside_fraction(v, f, K, pose, 64, 64) == 0.0
    pose[0, 3] = 26 / 64  # centres 46..69: 64..69 outside, 6 of 24 columns
    assert abs(outside_fraction(v, f, K, pose, 64, 64) - 0.25) < 1e-9
    v2, f2, behind = _square(0.1875, -1.0)
    assert outside_fraction(v2, f2, K, behind, 64, 64) == 1.0
