"""Estimation speed: milliseconds per 640x480 photo, split into network, matching and PnP.

    python benchmarks/estimate.py [--objects 1 10 100] [--images 10] [--backbone ...]
        [--catalogues 1 10 100 1000] [--identification-only]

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

Real photos (--real RUN REPO DATASET): the estimate of each instance of a data set
(`rgb2cad evaluate`'s bop:/pix3d:/views: specs) with its annotated box and object, warm (one
instance first, untimed), with the default settings and without the pose search side by
side: ms per instance, and its ratio to the network's own forward pass measured warm in the
same run (the target: at most 4x); PoseResult.seconds["network"], the network's time inside
the estimates, is printed beside it with the ratio to it: on a noisy machine the warm pass
swings by a third within minutes, and the network's time inside the same estimates is the
steadier denominator (it is measured on the same photos at the same moments).
--identify adds rows without the object given (every object of the repository tried): the
pose search for the objects the cheap stages leave in doubt (the default) and for all 5 PnP
candidates.

Identification (--catalogues): which object of a catalogue of 1 to 1000 synthetic objects a
photo shows, by matching every object exactly (matching.match_object, as `estimate` does
below CatalogueConfig.index_from objects) and by the catalogue index's shortlist followed by
exact matching of the shortlisted objects (FAISS where installed), side by side: ms per
photo and top-1 accuracy. The synthetic descriptors are unit vectors near a 128-dimensional
subspace of the 2048-d space with decaying energy (the real LM-O repository holds 96 % of its
energy in 128 directions), 500 per object (the LM-O repository's mean is about 415); a photo
is 200 of one object's descriptors with noise of norm about --noise each.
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


def synthetic_catalogue(n: int, per_object: int = 500, dim: int = 2048, rank: int = 128,
                        seed: int = 0) -> dict[str, ObjectRepository]:
    """n objects of unit descriptors near one low-rank subspace (see the module's text)."""
    basis = np.random.default_rng(seed).standard_normal((rank, dim)).astype(np.float32)
    basis *= np.exp(-np.arange(rank) / 40.0).astype(np.float32)[:, None]
    repos = {}
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        desc = rng.standard_normal((per_object, rank), dtype=np.float32) @ basis
        desc += 0.05 * rng.standard_normal((per_object, dim), dtype=np.float32)
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        views = 20
        repos[f"obj{i:04d}"] = ObjectRepository(
            f"obj{i:04d}", desc, rng.uniform(-0.5, 0.5, (per_object, 3)),
            np.arange(per_object) % views, rng.uniform(size=per_object),
            np.tile(np.eye(4), (views, 1, 1)), np.eye(3), np.zeros((views, 8)),
            np.zeros((0, 3)), np.zeros((0, 3), int), 1.0, "z")
    return repos


def synthetic_photo(repo: ObjectRepository, rng: np.random.Generator, noise: float,
                    keypoints: int = 200) -> np.ndarray:
    """(keypoints, D) unit descriptors: the object's own, each moved by noise of that norm."""
    desc = repo.descriptors[rng.choice(len(repo.descriptors), keypoints, replace=False)]
    desc = desc + noise / np.sqrt(desc.shape[1]) * rng.standard_normal(desc.shape,
                                                                         dtype=np.float32)
    return desc / np.linalg.norm(desc, axis=1, keepdims=True)


def identification(sizes: list[int], photos: int, noise: float) -> None:
    from rgb2cad.pipeline.estimate.config import CatalogueConfig, MatchConfig
    from rgb2cad.pipeline.estimate.matching import match_object
    from rgb2cad.pipeline.estimate.shortlist import CatalogueIndex

    start = time.perf_counter()
    catalogue = synthetic_catalogue(max(sizes))
    print(f"identification: {max(sizes)} synthetic objects made in "
          f"{time.perf_counter() - start:.0f} s; {photos} photos per row, noise {noise}")
    match, config = MatchConfig(), CatalogueConfig(index_from=1)
    rng = np.random.default_rng(1)
    for n in sizes:
        repos = dict(list(catalogue.items())[:n])
        ids = list(repos)
        truth = [ids[int(rng.integers(n))] for _ in range(photos)]
        queries = [synthetic_photo(repos[t], rng, noise) for t in truth]
        start = time.perf_counter()
        index = CatalogueIndex.build(lambda repos=repos: iter(
            (oid, r.descriptors) for oid, r in repos.items()), config)
        built = time.perf_counter() - start
        rows = {}
        for label in ("exact", "index"):
            right, start = 0, time.perf_counter()
            for desc, oid in zip(queries, truth, strict=True):
                features = _Descriptors(desc)
                shown = repos if label == "exact" else {
                    o: repos[o] for o in index.shortlist(desc, config)}
                scores = {o: match_object(features, r, match).score for o, r in shown.items()}
                right += max(scores, key=scores.get) == oid
            rows[label] = ((time.perf_counter() - start) / photos * 1000, right / photos)
        (te, ae), (ti, ai) = rows["exact"], rows["index"]
        print(f"{n:5d} objects: exact {te:8.1f} ms/photo, top-1 {ae:.2f} | index "
              f"({index.backend}, built in {built:.1f} s) {ti:7.1f} ms/photo, top-1 {ai:.2f} "
              f"| exact/index {te / ti:5.1f}x")


@dataclasses.dataclass
class _Descriptors:
    """What match_object reads of a photo's features."""

    descriptors: np.ndarray


def real_photos(run_dir: str, repo_path: str, spec: str, every: int, min_visib: float,
                identify: bool) -> None:
    from pathlib import Path

    from rgb2cad.pipeline.datasets import load_dataset, select_instances

    instances, _ = load_dataset(spec)
    instances = select_instances(instances, min_visib, every)
    print(f"real photos: {spec}, {len(instances)} instances (every {every}, visible >= "
          f"{min_visib}), {torch.get_num_threads()} CPU threads")
    rows = [("defaults", EstimateConfig(), True),
            ("--search-candidates 0", EstimateConfig().replace(search__candidates=0), True)]
    if identify:  # every object of the repository tried, as `estimate` without --object
        rows += [("catalogue, defaults", EstimateConfig(), False),
                 ("catalogue, all searched", EstimateConfig().replace(
                     catalogue__search_doubt=0.0), False)]
    images = {inst.image: inst.read("rgb") for inst in instances[:1]}
    # The network's own forward pass, warm (its median over 10 runs on the first instance),
    # the ratio's denominator; the network's time inside each estimate is printed beside it.
    estimator = Estimator.load(Path(run_dir), Path(repo_path), EstimateConfig())
    first = instances[0]
    forward = []
    for _ in range(11):
        features = photo_features(estimator.model, images[first.image], first.K, first.bbox,
                                  estimator.config)
        forward.append(features.seconds)
    n = float(np.median(forward[1:])) * 1000
    print(f"  network forward pass (warm, median of 10): {n:.1f} ms")
    for label, config, given in rows:
        estimator = Estimator.load(Path(run_dir), Path(repo_path), config)
        total, network, right, named = [], [], 0, 0
        for k, inst in enumerate(instances):
            if inst.image not in images:
                images[inst.image] = inst.read("rgb")
            object_id = inst.object_id if given else None
            if k == 0:  # compiles and loads what the first photo needs
                estimator.estimate(images[inst.image], inst.K, inst.bbox, object_id)
            start = time.perf_counter()
            found = estimator.estimate(images[inst.image], inst.K, inst.bbox, object_id)
            total.append(time.perf_counter() - start)
            network.append(found.seconds["network"])
            named += found.object_id == inst.object_id
            right += found.object_id == inst.object_id and _within_30_degrees(
                found.cam_from_obj, inst)
        t, inside = np.mean(total) * 1000, np.mean(network) * 1000
        which = "" if given else f", right object {named / len(total):.2f}"
        print(f"  {label:24s}: {t:7.1f} ms per instance (median "
              f"{np.median(total) * 1000:.1f}), {t / n:5.1f}x the network (inside the "
              f"estimate {inside:5.1f} ms: {t / inside:4.1f}x); Acc_pi/6 "
              f"{right / len(total):.2f}{which}", flush=True)


def _within_30_degrees(cam_from_obj: np.ndarray, inst) -> bool:
    from rgb2cad.geometry.viewpoint import geodesic_distances

    return bool(geodesic_distances(cam_from_obj[:3, :3],
                                   inst.cam_from_obj[None, :3, :3])[0] < np.pi / 6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, nargs="+", default=[1, 10, 100])
    parser.add_argument("--images", type=int, default=10)
    parser.add_argument("--backbone", default="efficientnet-lite0")
    parser.add_argument("--catalogues", type=int, nargs="+", default=[1, 10, 100, 1000])
    parser.add_argument("--photos", type=int, default=20, help="per identification row")
    parser.add_argument("--noise", type=float, default=1.0)
    parser.add_argument("--identification-only", action="store_true")
    parser.add_argument("--real", nargs=3, metavar=("RUN", "REPO", "DATASET"),
                        help="time estimation on a data set's real photos (only that)")
    parser.add_argument("--every", type=int, default=8, help="with --real: every Nth instance")
    parser.add_argument("--min-visib", type=float, default=0.5, help="with --real")
    parser.add_argument("--identify", action="store_true",
                        help="with --real: also without the object given (the repository's "
                        "objects as the catalogue), searching the doubtful or all")
    args = parser.parse_args()
    if args.real:
        real_photos(*args.real, args.every, args.min_visib, args.identify)
        return
    if args.catalogues:
        identification(args.catalogues, args.photos, args.noise)
    if args.identification_only:
        return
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
