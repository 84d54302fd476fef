"""rgb2cad: object pose in RGB photos from textureless CAD models.

The stages' entry functions and the Estimator are importable from here (docs/api.md):

    from rgb2cad import Estimator, EstimateConfig
    estimator = Estimator.load("runs/mine", "repo.h5")
    result = estimator.estimate(rgb, K, bbox=(x0, y0, x1, y1))

They load on first use, so `import rgb2cad` stays cheap (no torch, no h5py).
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rgb2cad")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

_PUBLIC = {
    "render_cache": "rgb2cad.pipeline.render",
    "RenderConfig": "rgb2cad.pipeline.render",
    "RenderOptions": "rgb2cad.pipeline.render",
    "RGBDConfig": "rgb2cad.pipeline.render",
    "train": "rgb2cad.model.train",
    "TrainConfig": "rgb2cad.model.train",
    "export_repository": "rgb2cad.pipeline.export",
    "ExportConfig": "rgb2cad.pipeline.export",
    "run_estimate": "rgb2cad.pipeline.estimate",
    "Estimator": "rgb2cad.pipeline.estimate",
    "EstimateConfig": "rgb2cad.pipeline.estimate",
    "PoseResult": "rgb2cad.pipeline.estimate",
    "evaluate": "rgb2cad.pipeline.evaluate",
    "EvaluateConfig": "rgb2cad.pipeline.evaluate",
    "run_demo": "rgb2cad.pipeline.demo",
    "DemoConfig": "rgb2cad.pipeline.demo",
}
__all__ = ["__version__", *_PUBLIC]


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'rgb2cad' has no attribute {name!r}")
