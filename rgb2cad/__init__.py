"""rgb2cad: object pose in RGB photos from textureless CAD models."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rgb2cad")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
