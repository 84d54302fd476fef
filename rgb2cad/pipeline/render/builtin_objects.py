"""Built-in CAD models made from primitives, so that a first run needs no download.

Units are metres, +z is up, and each model rests on z = 0. The files are written as binary
PLY; the same code writes the same bytes, so their shards stay cached between runs.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np


def _box(extents, center):
    import trimesh

    return trimesh.creation.box(extents=extents, transform=_translation(center))


def _cylinder(radius, height, center, axis="z", sections=32):
    import trimesh

    mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    return _oriented(mesh, axis, center)


def _ring(r_inner, r_outer, height, center, axis="z", sections=32):
    import trimesh

    mesh = trimesh.creation.annulus(r_min=r_inner, r_max=r_outer, height=height,
                                    sections=sections)
    return _oriented(mesh, axis, center)


def _translation(center) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, 3] = center
    return transform


def _oriented(mesh, axis: str, center):
    """Turn a z-aligned primitive to `axis` and move it to `center`."""
    rotations = {
        "z": np.eye(3),
        "x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
        "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    }
    transform = _translation(center)
    transform[:3, :3] = rotations[axis]
    mesh.apply_transform(transform)
    return mesh


def _legs(width, depth, height, thickness, inset=0.0):
    half_w, half_d = width / 2 - thickness / 2 - inset, depth / 2 - thickness / 2 - inset
    return [_box((thickness, thickness, height), (sx * half_w, sy * half_d, height / 2))
            for sx in (-1, 1) for sy in (-1, 1)]


def chair():
    parts = _legs(0.45, 0.45, 0.45, 0.04)
    parts.append(_box((0.45, 0.45, 0.05), (0, 0, 0.475)))
    parts.append(_box((0.45, 0.04, 0.5), (0, 0.205, 0.75)))  # backrest on the +y side
    parts.append(_box((0.37, 0.03, 0.06), (0, 0.205, 0.55)))
    return parts


def table():
    # A drawer under one long side and a stretcher near one end break the table's symmetry.
    return [*_legs(1.2, 0.7, 0.72, 0.06, inset=0.05), _box((1.2, 0.7, 0.04), (0, 0, 0.74)),
            _box((0.5, 0.3, 0.12), (0.2, -0.15, 0.66)), _box((0.04, 0.5, 0.05), (-0.5, 0, 0.2))]


def bed():
    return [
        _box((1.4, 2.0, 0.3), (0, 0, 0.2)),
        _box((1.3, 1.9, 0.18), (0, -0.02, 0.44)),  # mattress
        _box((1.4, 0.06, 0.9), (0, 1.03, 0.45)),  # headboard
        _box((1.4, 0.05, 0.45), (0, -1.025, 0.225)),  # footboard
        _box((0.5, 0.3, 0.1), (-0.33, 0.8, 0.58)),  # pillow off-centre
    ]


def desk():
    return [
        _box((1.4, 0.7, 0.04), (0, 0, 0.74)),
        _box((0.04, 0.7, 0.72), (-0.68, 0, 0.36)),
        _box((0.45, 0.65, 0.6), (0.455, 0, 0.42)),  # drawer block on the right
        _box((1.3, 0.02, 0.4), (-0.1, 0.34, 0.5)),  # modesty panel at the back
        _box((0.12, 0.02, 0.02), (0.455, -0.335, 0.55)),  # drawer handle
    ]


def sofa():
    return [
        _box((2.0, 0.9, 0.4), (0, 0, 0.2)),
        _box((2.0, 0.2, 0.5), (0, 0.35, 0.65)),  # back
        _box((0.2, 0.9, 0.25), (-0.9, 0, 0.525)),  # arms
        _box((0.2, 0.9, 0.25), (0.9, 0, 0.525)),
        _box((0.78, 0.65, 0.12), (-0.4, -0.1, 0.46)),  # two seat cushions
        _box((0.78, 0.65, 0.12), (0.4, -0.1, 0.46)),
    ]


def mug():
    import trimesh

    handle = trimesh.creation.torus(major_radius=0.03, minor_radius=0.008,
                                    major_sections=32, minor_sections=12)
    return [
        _ring(0.037, 0.042, 0.1, (0, 0, 0.05)),
        _cylinder(0.042, 0.008, (0, 0, 0.004)),
        _oriented(handle, "y", (0.058, 0, 0.05)),
    ]


def hammer():
    return [
        _cylinder(0.014, 0.3, (0, 0, 0.15), sections=24),
        _box((0.11, 0.03, 0.03), (0.015, 0, 0.31)),
        _box((0.04, 0.022, 0.05), (-0.06, 0, 0.33)),  # claw, so the head is not symmetric
    ]


def wrench():
    import trimesh

    # The open jaw is turned 15 degrees in the plane, as on a real open-end wrench: a flat
    # wrench with a straight jaw looks the same after a half turn about its handle.
    jaw = [_box((0.012, 0.034, 0.01), (-0.106, 0, 0.005)),
           _box((0.026, 0.01, 0.01), (-0.125, 0.012, 0.005)),
           _box((0.026, 0.01, 0.01), (-0.125, -0.012, 0.005))]
    turn = trimesh.transformations.rotation_matrix(np.radians(15.0), (0, 0, 1), (-0.1, 0, 0))
    for part in jaw:
        part.apply_transform(turn)
    return [
        _box((0.2, 0.022, 0.008), (0, 0, 0.004)),
        _ring(0.012, 0.022, 0.01, (0.11, 0, 0.005)),
        *jaw,
    ]


def screwdriver():
    return [
        _cylinder(0.016, 0.1, (0, 0, 0.05), sections=6),  # hexagonal handle
        _cylinder(0.004, 0.12, (0, 0, 0.16), sections=16),
        _box((0.008, 0.0015, 0.012), (0, 0, 0.226)),
        # A clip standing off the handle: without it the screwdriver is nearly symmetric
        # about its axis, and its turn about it shows in no photo.
        _box((0.01, 0.012, 0.07), (0.02, 0, 0.065)),
    ]


BUILTIN_OBJECTS: dict[str, Callable[[], list]] = {
    "chair": chair, "table": table, "bed": bed, "desk": desk, "sofa": sofa,
    "mug": mug, "hammer": hammer, "wrench": wrench, "screwdriver": screwdriver,
}


def builtin_mesh(name: str):
    """One built-in model as a trimesh.Trimesh."""
    import trimesh

    return trimesh.util.concatenate(BUILTIN_OBJECTS[name]())


def write_builtin_objects(folder: Path, names: list[str] | None = None) -> Path:
    """Write the built-in models to `folder` as <name>.ply (unchanged files are kept)."""
    from rgb2cad.cache.atomic import atomic_path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name in names or list(BUILTIN_OBJECTS):
        data = builtin_mesh(name).export(file_type="ply")
        path = folder / f"{name}.ply"
        if path.is_file() and path.read_bytes() == data:
            continue
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
    return folder
