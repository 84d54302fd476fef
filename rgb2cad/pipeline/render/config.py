"""Configuration of the render stage."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np

from rgb2cad.geometry.camera import intrinsics_from_fov
from rgb2cad.geometry.viewpoint import grid_angles, look_at_pose


@dataclass(frozen=True)
class RenderConfig:
    """What decides the rendered pixels; its JSON is part of every shard's cache key."""

    az_step_deg: float = 15.0  # azimuth every 15 degrees, as in the paper
    el_step_deg: float = 15.0  # elevations strictly inside (-90, 90): -75..75 by default
    size: int = 224  # square image side, px
    fov_deg: float = 40.0  # horizontal field of view; one fixed K per cache
    # Camera distances as multiples of the distance at which the mesh's bounding sphere just
    # fills the field of view; each factor >= 1 keeps the whole object in the frame.
    distance_factors: tuple[float, ...] = (1.1, 1.4, 1.8)
    up_axis: str = "z"  # the CAD axis that elevation is measured from

    def __post_init__(self) -> None:
        if self.size < 8:
            raise ValueError(f"--size must be at least 8 px, got {self.size}")
        if not self.distance_factors or min(self.distance_factors) < 1.0:
            raise ValueError(
                "distance factors must be >= 1 (smaller ones crop the object), "
                f"got {self.distance_factors}"
            )
        if self.up_axis not in ("x", "y", "z"):
            raise ValueError(f"--up-axis must be x, y or z, got {self.up_axis!r}")
        intrinsics_from_fov(self.size, self.fov_deg)  # validates the field of view
        grid_angles(self.az_step_deg, "azimuth")
        grid_angles(self.el_step_deg, "elevation")

    def to_json(self) -> str:
        """Canonical JSON (sorted keys), the form that is hashed and stored in shards."""
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RenderConfig:
        fields = json.loads(text)
        fields["distance_factors"] = tuple(fields["distance_factors"])
        return cls(**fields)

    def K(self) -> np.ndarray:
        """(3, 3) intrinsics shared by every view of the cache."""
        return intrinsics_from_fov(self.size, self.fov_deg)

    def num_views(self) -> int:
        return (
            len(grid_angles(self.az_step_deg, "azimuth"))
            * len(grid_angles(self.el_step_deg, "elevation"))
            * len(self.distance_factors)
        )


@dataclass(frozen=True)
class ViewGrid:
    """The views of one object. Arrays have N = num_views rows, ordered distance-major,
    then elevation, then azimuth."""

    azimuth: np.ndarray  # (N,) radians
    elevation: np.ndarray  # (N,) radians
    distance: np.ndarray  # (N,) CAD units, camera centre to the mesh's bounding-box centre
    cam_from_obj: np.ndarray  # (N, 4, 4)


def fit_distance(radius: float, fov_deg: float) -> float:
    """Distance at which a sphere of `radius` just fills a field of view of `fov_deg`."""
    return radius / np.sin(np.radians(fov_deg) / 2.0)


def view_grid(config: RenderConfig, bounds: np.ndarray) -> ViewGrid:
    """Camera poses for a mesh with axis-aligned bounds (2, 3) in its own frame."""
    bounds = np.asarray(bounds, dtype=np.float64)
    center = bounds.mean(axis=0)
    radius = 0.5 * float(np.linalg.norm(bounds[1] - bounds[0]))
    d_fit = fit_distance(radius, config.fov_deg)
    azimuths = grid_angles(config.az_step_deg, "azimuth")
    elevations = grid_angles(config.el_step_deg, "elevation")
    az, el, dist, poses = [], [], [], []
    for factor in config.distance_factors:
        for e in elevations:
            for a in azimuths:
                az.append(a)
                el.append(e)
                dist.append(factor * d_fit)
                poses.append(look_at_pose(center, factor * d_fit, a, e, 0.0, config.up_axis))
    return ViewGrid(np.array(az), np.array(el), np.array(dist), np.stack(poses))
