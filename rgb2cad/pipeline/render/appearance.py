"""Randomised colour renders for training the RGB branch: cameras, materials, lights, clutter.

All randomness is drawn here, in the parent process, from a seed derived from the mesh's hash
and the config: the same mesh and settings give the same images, and Blender only applies
what it is told.
"""

from __future__ import annotations

import colorsys
import dataclasses
import hashlib
import json
from dataclasses import dataclass

import numpy as np

from rgb2cad.geometry.camera import intrinsics_from_fov, invert_pose
from rgb2cad.geometry.viewpoint import look_at_pose
from rgb2cad.pipeline.render.config import fit_distance


@dataclass(frozen=True)
class RGBDConfig:
    """Colour renders with aligned object depth; its JSON is part of each rgbd shard's key."""

    views: int = 0  # colour views per object; 0 renders none
    size: int = 224
    fov_deg: float = 40.0
    samples: int = 16  # Cycles samples per pixel
    seed: int = 0  # another seed gives other cameras and looks (held-out test images)
    distance_range: tuple[float, float] = (1.1, 1.8)  # multiples of the fit distance
    inplane_deg: float = 30.0  # in-plane rotation drawn from +-inplane_deg
    shift: float = 0.15  # look-at target moves up to shift x radius from the centre
    clutter: int = 6  # distractor objects behind and beside the object
    up_axis: str = "z"

    def __post_init__(self) -> None:
        if self.views < 0 or self.samples < 1 or self.size < 8:
            raise ValueError("rgbd views must be >= 0, samples >= 1 and size >= 8")
        if min(self.distance_range) < 1.0:
            raise ValueError("rgbd distances must be >= 1 (smaller ones crop the object)")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RGBDConfig:
        fields = json.loads(text)
        fields["distance_range"] = tuple(fields["distance_range"])
        return cls(**fields)

    def K(self) -> np.ndarray:
        return intrinsics_from_fov(self.size, self.fov_deg)


def _colour(rng: np.random.Generator) -> list[float]:
    h, s, v = rng.uniform(0, 1), rng.uniform(0, 1) ** 0.7, rng.uniform(0.05, 1.0)
    return list(colorsys.hsv_to_rgb(h, s, v))


def _look(rng: np.random.Generator) -> dict:
    plain = rng.uniform() < 0.4  # a plain colour, or a two-colour noise "texture"
    first = _colour(rng)
    return {"colors": [first, first if plain else _colour(rng)],
            "noise_scale": float(rng.uniform(1.0, 30.0)), "roughness": float(rng.uniform(0.1, 1)),
            "metallic": float(rng.uniform(0.0, 0.5) if rng.uniform() < 0.3 else 0.0)}


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def rgbd_plan(config: RGBDConfig, bounds: np.ndarray, seed_text: str):
    """Cameras and looks of an object's colour views.

    Args:
        bounds: (2, 3) the mesh's bounding box; seed_text: e.g. the mesh's sha256.
    Returns:
        cam_from_obj (N, 4, 4) and N dicts of per-view appearance for the Blender worker.
    """
    digest = hashlib.sha256(f"{seed_text}/{config.to_json()}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    centre = bounds.mean(axis=0)
    radius = 0.5 * float(np.linalg.norm(bounds[1] - bounds[0]))
    d_fit = fit_distance(radius * (1.0 + config.shift), config.fov_deg)
    poses, looks = [], []
    for _ in range(config.views):
        azimuth = rng.uniform(-np.pi, np.pi)
        elevation = np.arcsin(rng.uniform(-0.97, 0.97))  # uniform on the sphere, off the poles
        inplane = np.radians(rng.uniform(-config.inplane_deg, config.inplane_deg))
        distance = d_fit * rng.uniform(*config.distance_range)
        target = centre + rng.uniform(-config.shift, config.shift, 3) * radius
        pose = look_at_pose(target, distance, azimuth, elevation, inplane, config.up_axis)
        cam_centre = invert_pose(pose)[:3, 3]
        to_camera = (cam_centre - centre) / np.linalg.norm(cam_centre - centre)
        lights = []
        for _ in range(2):
            direction = _unit(rng)
            direction += 0.8 * to_camera  # mostly from the camera's side
            at = centre + direction / np.linalg.norm(direction) * distance * rng.uniform(0.8, 1.5)
            d = float(np.linalg.norm(at - centre))
            # Inverse-square falloff: scaling power with d^2 keeps exposure unit-independent.
            lights.append({"location": at.tolist(), "energy": float(4 * np.pi * d * d
                                                                    * rng.uniform(1.0, 5.0)),
                           "color": list(colorsys.hsv_to_rgb(rng.uniform(0, 1),
                                                             rng.uniform(0, 0.3), 1.0)),
                           "radius": float(radius * rng.uniform(0.05, 0.5))})
        clutter = []
        for _ in range(config.clutter):
            direction = _unit(rng)
            if direction @ to_camera > -0.2:  # keep distractors behind or beside the object
                direction -= (direction @ to_camera + 0.2 + rng.uniform(0, 0.8)) * to_camera
                direction /= np.linalg.norm(direction)
            clutter.append({**_look(rng), "visible": bool(rng.uniform() < 0.8),
                            "location": (centre + direction * radius
                                         * rng.uniform(1.3, 2.5)).tolist(),
                            "rotation": rng.uniform(0, 2 * np.pi, 3).tolist(),
                            "scale": (radius * rng.uniform(0.15, 0.6, 3)).tolist()})
        poses.append(pose)
        looks.append({"object": _look(rng), "world_color": _colour(rng),
                      "world_strength": float(rng.uniform(0.2, 1.5)), "lights": lights,
                      "clutter": clutter})
    return np.stack(poses) if poses else np.zeros((0, 4, 4)), looks
