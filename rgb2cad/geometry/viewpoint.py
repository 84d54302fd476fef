"""Viewpoints: azimuth, elevation, in-plane rotation and the camera poses they define.

Definitions (docs/conventions.md states them with pictures in words):
- The object's up axis is one of its own axes (+z by default). Azimuth and elevation are the
  spherical angles of the direction from the object's centre to the camera, in a right-handed
  "canonical" frame whose z is the up axis: direction = (cos el cos az, cos el sin az, sin el).
- At in-plane rotation 0 the camera looks at the centre, its x axis (image right) is horizontal
  (perpendicular to up) and the up axis projects upwards in the image (-y).
- In-plane rotation theta turns the camera about its optical axis: R = Rz(theta) @ R0, where
  Rz(theta) = [[cos, -sin, 0], [sin, cos, 0], [0, 0, 1]] acts on camera coordinates. With y
  down, a positive theta turns the image content clockwise on screen.
All angles are in radians.
"""

from __future__ import annotations

import numpy as np

# canonical_from_obj for each choice of up axis: cyclic permutations keep the frame right-handed.
_CANONICAL_FROM_OBJ = {
    "z": np.eye(3),
    "y": np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "x": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
}


def canonical_from_obj(up_axis: str) -> np.ndarray:
    """(3, 3) rotation from the CAD frame to the frame whose +z is `up_axis` ('x', 'y' or 'z')."""
    try:
        return _CANONICAL_FROM_OBJ[up_axis]
    except KeyError:
        raise ValueError(f"up axis must be 'x', 'y' or 'z', got {up_axis!r}") from None


def rotation_from_angles(
    azimuth: float, elevation: float, inplane: float = 0.0, up_axis: str = "z"
) -> np.ndarray:
    """cam_from_obj rotation (3, 3) of a camera at (azimuth, elevation, inplane).

    Well defined at the poles (elevation = +-pi/2): the image's x axis stays the horizontal
    direction (-sin az, cos az, 0), so azimuth still sets the roll there.
    """
    ca, sa = np.cos(azimuth), np.sin(azimuth)
    ce, se = np.cos(elevation), np.sin(elevation)
    x_axis = np.array([-sa, ca, 0.0])
    z_axis = -np.array([ce * ca, ce * sa, se])
    y_axis = np.cross(z_axis, x_axis)
    cam_from_canonical = np.stack([x_axis, y_axis, z_axis])
    ci, si = np.cos(inplane), np.sin(inplane)
    roll = np.array([[ci, -si, 0.0], [si, ci, 0.0], [0.0, 0.0, 1.0]])
    return roll @ cam_from_canonical @ canonical_from_obj(up_axis)


def angles_from_rotation(
    cam_from_obj_rot: np.ndarray, up_axis: str = "z"
) -> tuple[float, float, float]:
    """(azimuth, elevation, inplane) of a cam_from_obj rotation (3, 3); inverse of
    `rotation_from_angles`. Azimuth and in-plane lie in (-pi, pi], elevation in [-pi/2, pi/2].

    At the poles azimuth and in-plane rotation are one degree of freedom; in-plane is set to 0.
    """
    cam_from_canonical = np.asarray(cam_from_obj_rot) @ canonical_from_obj(up_axis).T
    view_dir = -cam_from_canonical[2]  # centre-to-camera direction in the canonical frame
    elevation = float(np.arcsin(np.clip(view_dir[2], -1.0, 1.0)))
    if np.hypot(view_dir[0], view_dir[1]) < 1e-9:
        x_axis = cam_from_canonical[0]
        return float(np.arctan2(-x_axis[0], x_axis[1])), elevation, 0.0
    azimuth = float(np.arctan2(view_dir[1], view_dir[0]))
    base = rotation_from_angles(azimuth, elevation, 0.0, "z")
    roll = cam_from_canonical @ base.T
    return azimuth, elevation, float(np.arctan2(roll[1, 0], roll[0, 0]))


def look_at_pose(
    center: np.ndarray,
    distance: float,
    azimuth: float,
    elevation: float,
    inplane: float = 0.0,
    up_axis: str = "z",
) -> np.ndarray:
    """cam_from_obj (4, 4) of a camera `distance` away from `center` (3,), looking at it."""
    rot = rotation_from_angles(azimuth, elevation, inplane, up_axis)
    cam_center = np.asarray(center, dtype=np.float64) - distance * rot[2]
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = -rot @ cam_center
    return pose


def grid_angles(step_deg: float, kind: str) -> np.ndarray:
    """Azimuths [0, 360) or elevations strictly inside (-90, 90), every `step_deg`, in radians.

    Elevations are symmetric about 0 and stop short of the poles, which azimuth cannot
    resolve; with 15 degrees that is -75..75 (11 rows), so every direction on the sphere lies
    within one step of a grid view.
    """
    if step_deg <= 0:
        raise ValueError(f"angle step must be positive, got {step_deg}")
    if kind == "azimuth":
        return np.radians(np.arange(0.0, 360.0 - 1e-9, step_deg))
    if kind == "elevation":
        k = int(np.ceil(90.0 / step_deg - 1e-9)) - 1
        return np.radians(step_deg * np.arange(-k, k + 1, dtype=np.float64))
    raise ValueError(f"kind must be 'azimuth' or 'elevation', got {kind!r}")


def geodesic_distances(rot_a: np.ndarray, rots: np.ndarray) -> np.ndarray:
    """Angles (N,) in radians of rot_a^T R for rotations rots (N, 3, 3): ||log(.)||_F / sqrt 2."""
    cos = (np.einsum("ij,nij->n", np.asarray(rot_a), np.asarray(rots)) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def geodesic_distance(rot_a: np.ndarray, rot_b: np.ndarray) -> float:
    """Angle in radians of rot_a^T rot_b, i.e. ||log(R1^T R2)||_F / sqrt(2)."""
    return float(geodesic_distances(rot_a, np.asarray(rot_b)[None])[0])
