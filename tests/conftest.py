"""Shared fixtures. Rendering fixtures use real bpy, EXR and HDF5 on tiny grids."""

from __future__ import annotations

from pathlib import Path

import pytest

from rgb2cad.model.network import NetworkConfig
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects
from rgb2cad.pipeline.render.config import RenderConfig

TINY = NetworkConfig(backbone="tiny", descriptor_dim=64, kpn_channels=32)
SHARED = Path(__file__).resolve().parents[2] / "shared"

# 4 azimuths x 3 elevations (-45, 0, 45) x 2 distances = 24 views of 64 x 64 px.
TINY_CONFIG = RenderConfig(az_step_deg=90.0, el_step_deg=45.0, size=64,
                           distance_factors=(1.1, 1.6))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not (SHARED / "data" / "real").is_dir():
        pytest.skip(f"{SHARED} is absent (a user's clone has no ../shared); CI provides it")
    return SHARED


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory) -> Path:
    """A render cache of two built-in objects (chair, mug) on the tiny grid."""
    root = tmp_path_factory.mktemp("tiny_cache")
    cad_dir = write_builtin_objects(root / "cad", ["chair", "mug"])
    summary = render_cache(cad_dir, root / "cache", TINY_CONFIG, RenderOptions(progress=False))
    assert summary.ok, summary.failed
    return root / "cache"


@pytest.fixture(scope="session")
def train_cache(tmp_path_factory) -> Path:
    """Chair and mug: a 30-degree depth grid and a few colour views, all 64 x 64 px."""
    from rgb2cad.pipeline.render.appearance import RGBDConfig

    root = tmp_path_factory.mktemp("train_cache")
    cad_dir = write_builtin_objects(root / "cad", ["chair", "mug"])
    config = RenderConfig(az_step_deg=30.0, el_step_deg=30.0, size=64, distance_factors=(1.2,))
    rgbd = RGBDConfig(views=6, size=64, samples=2, clutter=2)
    summary = render_cache(cad_dir, root / "cache", config, RenderOptions(progress=False),
                           rgbd=rgbd)
    assert summary.ok, summary.failed
    return root / "cache"


@pytest.fixture(scope="session")
def tiny_run(train_cache, tmp_path_factory):
    """A tiny network trained for 12 steps on train_cache."""
    from rgb2cad.model.train import TrainConfig, train

    run = tmp_path_factory.mktemp("tiny_run") / "run"
    train(train_cache, run, TrainConfig(steps=12, batch=2, size=64, workers=0, network=TINY),
          progress=False)
    return run


@pytest.fixture(scope="session")
def repo(train_cache, tiny_run, tmp_path_factory):
    """tiny_run's repository of train_cache's two objects."""
    from rgb2cad.pipeline.export import export_repository

    path = tmp_path_factory.mktemp("repo") / "repo.h5"
    summary = export_repository(train_cache, tiny_run, path, progress=False)
    assert sorted(summary.exported) == ["chair", "mug"] and not summary.failed
    return path
