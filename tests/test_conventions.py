"""Each rule of docs/conventions.md, pinned by a known answer."""

import numpy as np
import pytest

from rgb2cad.geometry.camera import (
    backproject_depth,
    intrinsics_from_fov,
    invert_pose,
    opencv_from_blender_camera,
    project,
    transform_points,
)
from rgb2cad.geometry.viewpoint import (
    angles_from_rotation,
    geodesic_distance,
    grid_angles,
    look_at_pose,
    rotation_from_angles,
)


def test_blender_camera_to_opencv_known_answer():
    # A Blender camera at (0, 0, 10) with identity rotation looks down world -z, image up = +y.
    world_from_cam_gl = np.eye(4)
    world_from_cam_gl[:3, 3] = [0.0, 0.0, 10.0]
    cam_from_world = invert_pose(opencv_from_blender_camera(world_from_cam_gl))
    # The origin is 10 in front (OpenCV z forward); world +y is up in the image (OpenCV -y).
    p = transform_points(cam_from_world, np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                                                   [1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(p, [[0, 0, 10], [0, -1, 10], [1, 0, 10]], atol=1e-12)


def test_blender_camera_conversion_is_its_own_inverse():
    pose = look_at_pose(np.array([1.0, 2.0, 3.0]), 5.0, 0.3, 0.4, 0.5)
    np.testing.assert_allclose(opencv_from_blender_camera(opencv_from_blender_camera(pose)), pose)


def test_principal_point_is_image_centre_in_opencv_pixels():
    K = intrinsics_from_fov(64, 90.0)
    assert K[0, 2] == K[1, 2] == 31.5
    assert K[0, 0] == pytest.approx(32.0)  # tan(45 deg) = 1: half width = f


def test_depth_is_z_depth_and_backprojection_closes():
    K = intrinsics_from_fov(8, 60.0)
    pose = look_at_pose(np.zeros(3), 4.0, 0.7, -0.2, 0.3)
    depth = np.full((8, 8), 4.0)
    depth[0, 0] = 0.0  # background
    points, pixels = backproject_depth(depth, K, pose)
    assert len(points) == 63
    # Every point lies on the plane z_cam = 4 (z-depth), not on a sphere of radius 4.
    np.testing.assert_allclose(transform_points(pose, points)[:, 2], 4.0)
    np.testing.assert_allclose(project(K, pose, points), pixels[:, ::-1], atol=1e-9)


def test_zero_angles_camera_on_plus_x_with_z_up():
    rot = rotation_from_angles(0.0, 0.0, 0.0)
    # Rows are the camera axes in the object frame: right = +y, down = -z, forward = -x.
    np.testing.assert_allclose(rot, [[0, 1, 0], [0, 0, -1], [-1, 0, 0]], atol=1e-12)
    pose = look_at_pose(np.array([1.0, 1.0, 1.0]), 2.0, 0.0, 0.0)
    np.testing.assert_allclose(invert_pose(pose)[:3, 3], [3.0, 1.0, 1.0], atol=1e-12)


def test_elevation_raises_the_camera_and_azimuth_turns_it_counterclockwise():
    centre = np.zeros(3)
    cam = invert_pose(look_at_pose(centre, 1.0, np.pi / 2, np.pi / 6))[:3, 3]
    np.testing.assert_allclose(cam, [0.0, np.cos(np.pi / 6), 0.5], atol=1e-12)


def test_positive_inplane_turns_image_content_clockwise():
    K = intrinsics_from_fov(101, 60.0)
    up_point = np.array([[0.0, 0.0, 0.1]])  # above the centre when seen from the side
    base = look_at_pose(np.zeros(3), 2.0, 0.0, 0.0, 0.0)
    rolled = look_at_pose(np.zeros(3), 2.0, 0.0, 0.0, np.pi / 2)
    u0, v0 = project(K, base, up_point)[0]
    u1, v1 = project(K, rolled, up_point)[0]
    assert v0 < 50 and u0 == pytest.approx(50)  # up in the image (y down)
    assert u1 > 50 and v1 == pytest.approx(50)  # turned clockwise: now right of the centre


@pytest.mark.parametrize("up_axis", ["x", "y", "z"])
def test_angles_round_trip(up_axis):
    rng = np.random.default_rng(0)
    for _ in range(50):
        az, inplane = rng.uniform(-np.pi, np.pi, 2)
        el = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3)
        rot = rotation_from_angles(az, el, inplane, up_axis)
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0)
        np.testing.assert_allclose(angles_from_rotation(rot, up_axis), (az, el, inplane),
                                   atol=1e-9)


def test_up_axis_y_puts_the_pole_on_plus_y():
    cam = invert_pose(look_at_pose(np.zeros(3), 3.0, 0.0, np.pi / 2, 0.0, "y"))[:3, 3]
    np.testing.assert_allclose(cam, [0.0, 3.0, 0.0], atol=1e-12)


def test_pole_is_well_defined():
    rot = rotation_from_angles(0.4, np.pi / 2, 0.0)
    az, el, inplane = angles_from_rotation(rot)
    assert (az, el, inplane) == pytest.approx((0.4, np.pi / 2, 0.0))


def test_grid_angles_cover_the_sphere_short_of_the_poles():
    assert len(grid_angles(15, "azimuth")) == 24
    np.testing.assert_allclose(np.degrees(grid_angles(15, "elevation")), np.arange(-75, 76, 15))
    np.testing.assert_allclose(np.degrees(grid_angles(40, "elevation")), [-80, -40, 0, 40, 80])
    with pytest.raises(ValueError):
        grid_angles(0, "azimuth")


def test_geodesic_distance_known_answers():
    a = rotation_from_angles(0.0, 0.0, 0.0)
    assert geodesic_distance(a, a) == pytest.approx(0.0, abs=1e-7)
    assert geodesic_distance(a, rotation_from_angles(0.0, 0.0, 0.5)) == pytest.approx(0.5)
    assert geodesic_distance(a, rotation_from_angles(np.pi, 0.0, 0.0)) == pytest.approx(np.pi)
