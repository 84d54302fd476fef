"""The shading agreement (geometry.shading) and the depth scan along a ray, against known
answers: normals of a plane and a sphere, shading drawn from a model's own normals."""

import numpy as np
import pytest

from rgb2cad.geometry.depth_raster import depth_map
from rgb2cad.geometry.pose_search import depth_scan, moved_along_ray
from rgb2cad.geometry.shading import shading_agreement, shading_region
from rgb2cad.geometry.viewpoint import look_at_pose

K = np.array([[200.0, 0, 63.5], [0, 200.0, 63.5], [0, 0, 1]])


def _plane_depth(a: float, b: float, c: float, size: int = 32) -> np.ndarray:
    """Z-depth of the plane n . X = -1 (n = (a, b, c)) seen through K: z = -1 / (n . ray)."""
    u, v = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return -1.0 / (rays @ np.array([a, b, c]))


def _normals(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The depth branch's normals (H, W, 3) of a depth map (H, W) and where they are valid."""
    import torch

    from rgb2cad.model.encoding import depth_to_normals

    normals = depth_to_normals(torch.from_numpy(depth)[None], torch.from_numpy(K)[None])
    normals = normals[0].permute(1, 2, 0).numpy()
    return normals, np.abs(normals).sum(-1) > 0


def _sphere_view():
    """A sphere's depth (128, 128) and its normals, seen from 3 units away."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    pose = look_at_pose(np.zeros(3), 3.0, 0.3, 0.2, 0.0, "z")
    depth = depth_map(np.asarray(sphere.vertices), np.asarray(sphere.faces), K, pose, 128, 128)
    return depth, _normals(depth)


def _harmonics(normals: np.ndarray, order: int) -> np.ndarray:
    """The real spherical harmonics (N, 4 or 9) of unit normals (N, 3), up to scale."""
    n0, n1, n2 = normals.T
    terms = [np.ones_like(n0), n0, n1, n2]
    if order == 2:
        terms += [n0 * n1, n0 * n2, n1 * n2, n0 ** 2 - n1 ** 2, 3 * n2 ** 2 - 1]
    return np.stack(terms, axis=1)


def _reference_agreement(image, depth, region, order: int = 1) -> float:
    """shading_agreement by its definition: numpy's least squares on the harmonics of the
    depth branch's normals, the region's pixels without one unexplained."""
    normals, valid = _normals(depth)
    covered = region & valid
    colours = image[region]
    total = ((colours - colours.mean(0)) ** 2).sum()
    design = _harmonics(normals[covered], order)
    coef, *_ = np.linalg.lstsq(design, image[covered], rcond=None)
    residual = ((image[covered] - design @ coef) ** 2).sum()
    unexplained = ((image[region & ~covered] - colours.mean(0)) ** 2).sum()
    return float(np.clip(1 - (residual + unexplained) / total, 0, 1))


def test_the_compiled_agreement_is_the_least_squares_fit_on_the_depth_branchs_normals():
    """A plane's normals are its normal; on a sphere seen through a mask that holes and
    overhangs it, the compiled fit gives numpy's least squares answer."""
    n = np.array([0.3, -0.2, -1.0])
    normals, valid = _normals(_plane_depth(*n))
    np.testing.assert_allclose(normals[valid], np.broadcast_to(n / np.linalg.norm(n),
                                                               (int(valid.sum()), 3)), atol=1e-9)
    depth, (normals, valid) = _sphere_view()
    rng = np.random.default_rng(1)
    shade = np.clip(normals @ np.array([0.2, -0.5, -0.8]), 0, None)
    image = np.stack([50 + 120 * shade, 30 + 90 * shade ** 2, 20 + 40 * shade], -1)
    image = image + rng.normal(0, 8, image.shape)
    region = shading_region(np.roll(depth > 0, 6, axis=1), 1)
    region[60:70, 60:70] = False
    expected = _reference_agreement(image, depth, region)
    assert 0.3 < expected < 0.95
    assert abs(shading_agreement(image, depth, K, region=region) - expected) < 1e-9
    assert abs(shading_agreement(image, depth, K, region > 0, erode_px=0) - expected) < 1e-9
    second = _reference_agreement(image, depth, region, order=2)
    assert expected < second < 0.95
    assert abs(shading_agreement(image, depth, K, region=region, order=2) - second) < 1e-9


def test_the_second_order_fits_a_light_the_first_cannot():
    """Colours quadratic in the normal (a light from two sides, a wide source) lie in the
    second order's span: it explains them fully, the first order hardly."""
    depth, (normals, valid) = _sphere_view()
    image = np.repeat((120 + 80 * (normals[..., 0] ** 2 - normals[..., 1] ** 2)
                       + 60 * normals[..., 0] * normals[..., 2])[..., None], 3, axis=-1)
    assert shading_agreement(image, depth, K, order=2) > 0.99
    assert shading_agreement(image, depth, K, order=1) < 0.5
    with pytest.raises(ValueError, match="order 3"):
        shading_agreement(image, depth, K, order=3)


def test_colours_drawn_from_the_normals_agree_fully_and_noise_does_not():
    depth, (normals, valid) = _sphere_view()
    light = np.array([0.4, -0.6, -0.7])
    shade = np.clip(normals @ light, 0, None)
    image = np.stack([40 + 150 * shade, 20 + 100 * shade, 10 + 60 * shade], -1)
    assert shading_agreement(image, depth, K) > 0.97
    rng = np.random.default_rng(0)
    assert shading_agreement(rng.uniform(0, 255, image.shape), depth, K) < 0.02
    assert shading_agreement(np.full(image.shape, 90.0), depth, K) == 0.0  # no variation
    assert shading_agreement(image, np.zeros_like(depth), K) == 0.0  # nothing seen


def test_a_smaller_silhouette_inside_the_mask_is_not_rewarded():
    """With a mask, the mask's pixels the silhouette does not cover count as unexplained:
    the same colours seen through a sphere half as wide agree less."""
    depth, (normals, valid) = _sphere_view()
    shade = np.clip(normals @ np.array([0.4, -0.6, -0.7]), 0, None)
    image = np.repeat((30 + 200 * shade)[..., None], 3, axis=-1)
    mask = depth > 0
    full = shading_agreement(image, depth, K, mask)
    small = depth.copy()
    rows, cols = np.nonzero(mask)
    centre = rows.mean(), cols.mean()
    far = (rows - centre[0]) ** 2 + (cols - centre[1]) ** 2 > (0.5 * np.ptp(rows) / 2) ** 2
    small[rows[far], cols[far]] = 0
    assert full > 0.95
    assert shading_agreement(image, small, K, mask) < 0.6 * full
    assert shading_agreement(image, small, K) > 0.9  # without a mask, its own pixels only


def test_a_move_along_the_ray_keeps_the_centres_projection():
    pose = look_at_pose(np.array([0.1, -0.2, 0.3]), 3.0, 0.7, 0.4, 0.1, "z")
    centre = np.array([0.1, -0.2, 0.3])
    moved = moved_along_ray(pose, centre, 1.1)
    before, after = pose[:3, :3] @ centre + pose[:3, 3], moved[:3, :3] @ centre + moved[:3, 3]
    np.testing.assert_allclose(after, 1.1 * before, atol=1e-12)
    np.testing.assert_allclose(moved[:3, :3], pose[:3, :3])


def test_the_depth_scan_finds_the_peak_a_pattern_search_would_miss():
    """A score with a local peak at the start and the higher one 5% farther: the scan's
    steps of 1% reach it; without a higher peak the start is kept."""
    pose = look_at_pose(np.zeros(3), 2.0, 0.0, 0.3, 0.0, "z")
    centre = np.zeros(3)

    def score(p):
        ratio = (p[:3, :3] @ centre + p[:3, 3])[2] / pose[2, 3]
        return max(0.5 - abs(ratio - 1.0) * 10, 0.9 - abs(ratio - 1.05) * 10)

    found, value = depth_scan(score, pose, centre, 0.08, 8)
    assert abs(found[2, 3] / pose[2, 3] - 1.05) < 1e-9 and abs(value - 0.9) < 1e-9
    same, kept = depth_scan(lambda p: 1.0 if p is pose or np.allclose(p, pose) else 0.5,
                            pose, centre, 0.08, 8)
    np.testing.assert_allclose(same, pose)
    assert kept == 1.0
