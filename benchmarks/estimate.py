"""Estimation speed: milliseconds per 640x480 photo, split into network, matching and PnP.

    python benchmarks/estimate.py [--objects 1 10 100] [--images 10] [--backbone ...]

The default backbone (EfficientNet-Lite0) is loaded once; repositories of 1, 10 and 100
objects hold 20 views x 100 keypoints of 2048-d descriptors each (their values do not change
the cost, so they are random). Each image is matched against every object, as `estimate`
does without --object. Target: under 100 ms per image per object on the 2-core machine.

Random descriptors make every PnP fail fast, so no hypothesis reaches verification, and these
repositories have no outline mesh, so there is no pose search. The last lines time those
steps: the silhouette of a 20480-face mesh against the keypoint map, for each of the
1 + view_hypotheses hypotheses of an object; then one object's whole estimate with an outline
mesh (the built-in mug, 1152 faces, and the 20480-face sphere), with the pose search and
its edge search (the default), the search without the edge search (--edge-candidates 0) and
no search (--search-candidates 0), measured side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.camera import intrinsics_from_fov
from rgb2cad.model.checkpoint import LoadedModel
from rgb2cad.model.network import NetworkConfig, QuadrupletNet
from rgb2cad.pipeline.estimate import EstimateConfig, Estimator, photo_features
from rgb2cad.pipeline.estimate.scoring import silhouette_fit
from rgb2cad.pipeline.render.builtin_objects import builtin_mesh


def fake_repository(object_id: str, rng: np.random.Generator, dim: int) -> ObjectRepository:
    m, views = 2000, 20
    desc = rng.normal(size=(m, dim)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return ObjectRepository(object_id, desc, rng.uniform(-0.5, 0.5, (m, 3)),
                            np.repeat(np.arange(views), m // views), rng.uniform(size=m),
                            np.tile(np.eye(4), (views, 1, 1)), np.eye(3),
                            rng.normal(size=(views, 112)), np.zeros((0, 3)),
                            np.zeros((0, 3), int), 1.0, "z")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, nargs="+", default=[1, 10, 100])
    parser.add_argument("--images", type=int, default=10)
    parser.add_argument("--backbone", default="efficientnet-lite0")
    args = parser.parse_args()
    config = NetworkConfig(backbone=args.backbone)
    net = QuadrupletNet(config).eval()
    model = LoadedModel(net, "rgb_net", {}, path=None)
    rng = np.random.default_rng(0)
    repos_all = {f"obj{i:03d}": fake_repository(f"obj{i:03d}", rng, config.descriptor_dim)
                 for i in range(max(args.objects))}
    K = intrinsics_from_fov(640, 60.0)
    K[1, 2] = 239.5
    images = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(args.images)]
    print(f"{args.backbone}, {torch.get_num_threads()} CPU threads, 640x480 photos, box of "
          f"200x200 px, {len(images)} images per row")
    for n in args.objects:
        estimator = Estimator(model, {k: repos_all[k] for k in list(repos_all)[:n]})
        estimator.estimate(images[0], K, (220, 140, 420, 340))
        parts = {"network": 0.0, "matching": 0.0, "pnp": 0.0}
        start = time.perf_counter()
        for image in images:
            found = estimator.estimate(image, K, (220, 140, 420, 340))
            for key in parts:
                parts[key] += found.seconds[key]
        total = (time.perf_counter() - start) / len(images) * 1000
        split = ", ".join(f"{k} {v / len(images) * 1000:.1f}" for k, v in parts.items())
        print(f"{n:4d} objects: {total:7.1f} ms/image ({split}); {total / n:6.1f} ms per "
              "image per object")
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    repo = dataclasses.replace(repos_all["obj000"], outline_vertices=np.asarray(sphere.vertices),
                               outline_faces=np.asarray(sphere.faces))
    config = EstimateConfig()
    features = photo_features(model, images[0], K, (220, 140, 420, 340), config)
    pose = np.eye(4)
    pose[2, 3] = 3.0
    start = time.perf_counter()
    for _ in range(20):
        silhouette_fit(features, repo, pose)
    per = (time.perf_counter() - start) / 20 * 1000
    hypotheses = 1 + config.matching.view_hypotheses
    print(f"verification, {len(sphere.faces)}-face mesh: {per:.2f} ms per hypothesis, "
          f"{per * hypotheses:.1f} ms per object ({hypotheses} hypotheses)")
    mug = builtin_mesh("mug")
    for name, mesh in (("mug", mug), ("sphere", sphere)):
        repo = dataclasses.replace(repo, outline_vertices=np.asarray(mesh.vertices),
                                   outline_faces=np.asarray(mesh.faces), size=1.0)
        row = []
        for label, cfg in (("search with edges and templates", config),
                           ("without templates", config.replace(templates__candidates=0)),
                           ("without edges", config.replace(edges__candidates=0)),
                           ("no search", config.replace(search__candidates=0))):
            # The first photo builds the edge templates, which the Estimator keeps.
            estimator = Estimator(model, {"obj000": repo}, cfg)
            estimator.estimate(images[0], K, (220, 140, 420, 340))
            start = time.perf_counter()
            for image in images:
                estimator.estimate(image, K, (220, 140, 420, 340))
            row.append(f"{label} {(time.perf_counter() - start) / len(images) * 1000:.1f}")
        print(f"1 object with a {len(mesh.faces)}-face outline ({name}): ms/image "
              + ", ".join(row))


if __name__ == "__main__":
    main()
