"""`rgb2cad estimate`: object pose in photos from a descriptor repository (no Blender).

Data flows: features (branch D on the crop around the object's box, K updated; locate finds
the box where none is given) -> matching (to the repository's keypoints) -> solve (RANSAC +
PnP on each hypothesis) -> search (placed views, edge templates, the edge search) scored by
scoring -> result (PoseResult). Estimator keeps a model and a repository between photos;
run_estimate is the stage's entry over a batch of files.
"""

from rgb2cad.pipeline.estimate.batch import EstimateSummary, find_images, run_estimate
from rgb2cad.pipeline.estimate.camera import CameraError, CameraOptions
from rgb2cad.pipeline.estimate.config import (
    EdgeConfig,
    EstimateConfig,
    LocateConfig,
    MatchConfig,
    RegionConfig,
    SearchConfig,
    TemplateConfig,
    VerifyConfig,
)
from rgb2cad.pipeline.estimate.estimator import Estimator, estimate_image
from rgb2cad.pipeline.estimate.features import EstimateError, PhotoFeatures, photo_features
from rgb2cad.pipeline.estimate.result import ObjectPose, PoseResult, write_results

__all__ = [
    "CameraError", "CameraOptions", "EdgeConfig", "EstimateConfig", "EstimateError",
    "EstimateSummary", "Estimator", "LocateConfig", "MatchConfig", "ObjectPose",
    "PhotoFeatures", "PoseResult", "RegionConfig", "SearchConfig", "TemplateConfig",
    "VerifyConfig", "estimate_image", "find_images", "photo_features", "run_estimate",
    "write_results",
]
