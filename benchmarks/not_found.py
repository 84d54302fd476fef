"""Calibrating "not found": the best pose's evidence on renders with the object and without.

    python benchmarks/not_found.py --run real-bench/run --repo real-bench/repository.h5 \
        --cache real-bench/cache [--out not-found-bench] [--views 4] [--workers 2] \
        [--bop ../shared/data/real/lmo-dev --every 8]

Renders held-out colour views of the catalogue (another seed than training's: other
cameras, looks and clutter) and estimates, with each view's box:
- present: the view's own object (is the pose right, within pi/6?);
- absent: the same view against the catalogue without its object (a query whose object is
  not in the repository);
- empty: photos with no object at all (uniform noise, blurred noise, flat grey, a smooth
  gradient) against each object in turn.
Prints the quantiles of the best pose's evidence (PoseResult.evidence, what --min-score
tests) and of its fit, and for each threshold the share of right poses kept and of absent
and empty answers refused, side by side. The threshold comes from renders only. With --bop,
the same on real photos afterwards, reported apart: each instance (at least half visible,
every N-th photo, its annotated box) against its own object and against the catalogue
without it. The real photos only measure what the renders' threshold does; nothing of them
sets it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from rgb2cad.geometry.viewpoint import geodesic_distance
from rgb2cad.images import read_image
from rgb2cad.pipeline.datasets import (
    load_bop,
    load_views,
    select_instances,
    write_views_dataset,
)
from rgb2cad.pipeline.estimate import EstimateConfig, Estimator
from rgb2cad.pipeline.estimate.config import MIN_SCORE
from rgb2cad.pipeline.render import RenderConfig, RenderOptions, RGBDConfig, render_cache

THRESHOLDS = (0.0, 0.01, 0.02, 0.05, 0.075, 0.1, 0.125, 0.15, 0.2, 0.3)
_WORKER: dict = {}


def held_out_views(cache: Path, out: Path, views: int) -> list:
    """Colour views of the cache's CAD models with seed 1 (training's are seed 0)."""
    cad_dir = Path(json.loads((cache / "index.json").read_text())["cad_dir"])
    settings = json.loads((cache / "render_config.json").read_text())["rgbd_config"]
    # JSON gives lists where the frozen config keeps (hashable) tuples.
    settings = {k: tuple(v) if isinstance(v, list) else v for k, v in settings.items()}
    rgbd = RGBDConfig(**{**settings, "views": views, "seed": 1})
    token = RenderConfig(az_step_deg=180.0, el_step_deg=90.0, size=32, distance_factors=(1.2,))
    summary = render_cache(cad_dir, out / "test_cache", token, RenderOptions(progress=False),
                           rgbd=rgbd)
    if not summary.ok:
        raise SystemExit(f"rendering failed: {summary.failed}")
    return load_views(write_views_dataset(out / "test_cache", out / "views"))


def empty_photos(out: Path, size: int) -> list[Path]:
    """Photos that hold no object: noise, blurred noise, flat grey, a gradient."""
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    gradient = np.linspace(0, 255, size, dtype=np.float32)
    photos = {"noise": noise, "blurred": cv2.GaussianBlur(noise, (0, 0), 3.0),
              "grey": np.full((size, size, 3), 128, np.uint8),
              "gradient": np.repeat(np.add.outer(gradient, gradient)[..., None] / 2, 3, axis=2)
              .astype(np.uint8)}
    (out / "empty").mkdir(parents=True, exist_ok=True)
    for name, image in photos.items():
        cv2.imwrite(str(out / "empty" / f"{name}.png"), image)
    return [out / "empty" / f"{name}.png" for name in photos]


def _start(run: str, repo: str, threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    config = EstimateConfig().replace(verify__min_score=0.0)
    _WORKER["estimator"] = Estimator.load(Path(run), Path(repo), config)


def _task(kind: str, image: str, K: list, bbox: list, objects: list[str], truth: list | None):
    """One estimate among `objects` only: (kind, fit, evidence, right within pi/6 or None)."""
    estimator = _WORKER["estimator"]
    full = estimator.repos
    estimator.repos = {o: full[o] for o in objects}
    try:
        found = estimator.estimate(read_image(Path(image)), np.array(K), tuple(bbox))
    finally:
        estimator.repos = full
    right = None
    if truth is not None:
        right = bool(found.ok and found.object_id == objects[0] and geodesic_distance(
            found.cam_from_obj[:3, :3], np.array(truth)[:3, :3]) < np.pi / 6)
    return kind, float(found.fit), float(found.evidence or 0.0), right


def _share(flags: np.ndarray) -> float:
    return float(np.mean(flags)) if len(flags) else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--repo", type=Path, required=True)
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("not-found-bench"))
    parser.add_argument("--views", type=int, default=4, help="held-out views per object")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--bop", type=Path, help="real photos (BOP layout) to check on after")
    parser.add_argument("--every", type=int, default=8, help="of --bop, every N-th photo")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    views = held_out_views(args.cache, args.out, args.views)
    objects = sorted({v.object_id for v in views})
    tasks = []
    for v in views:
        common = (str(v.image), v.K.tolist(), list(v.bbox))
        tasks.append(("present", *common, [v.object_id], v.cam_from_obj.tolist()))
        others = [o for o in objects if o != v.object_id]
        if others:
            tasks.append(("absent", *common, others, None))
    size = int(round(2 * views[0].K[0, 2] + 1))
    for photo in empty_photos(args.out, size):
        box = [size * 0.3, size * 0.3, size * 0.7, size * 0.7]
        tasks += [("empty", str(photo), views[0].K.tolist(), box, [o], None) for o in objects]
    if args.bop is not None:
        instances, _ = load_bop(args.bop)
        for inst in select_instances(instances, 0.5, args.every):
            common = (str(inst.image), inst.K.tolist(), list(inst.bbox))
            tasks.append(("real present", *common, [inst.object_id],
                          inst.cam_from_obj.tolist()))
            tasks.append(("real absent", *common,
                          [o for o in objects if o != inst.object_id], None))
    threads = max(1, (os.cpu_count() or 1) // args.workers)
    with ProcessPoolExecutor(args.workers, multiprocessing.get_context("spawn"),
                             initializer=_start,
                             initargs=(str(args.run), str(args.repo), threads)) as pool:
        results = list(pool.map(_task, *zip(*tasks, strict=True)))
    print(f"{len(views)} held-out views of {len(objects)} objects, "
          f"{sum(r[0] == 'empty' for r in results)} empty queries")
    for data, prefix in (("renders", ""), ("real photos", "real ")):
        rows = [r for r in results if r[0].startswith(prefix) and (prefix or "real" not in r[0])]
        if rows:
            _report(data, rows, prefix)
    (args.out / "fits.json").write_text(json.dumps(
        {"results": results, "config": dataclasses.asdict(EstimateConfig())}, indent=1))


def _report(data: str, rows: list, prefix: str) -> None:
    """The quantiles of evidence and fit per group, and the shares kept and refused."""
    right = np.array([r[3] for r in rows if r[0] == prefix + "present"], dtype=bool)
    print(f"\n{data}: right poses {right.mean():.2f} of {len(right)}")
    groups = {}
    for column, name in ((2, "evidence"), (1, "fit")):
        values = {k: np.array([r[column] for r in rows if r[0] == prefix + k])
                  for k in ("present", "absent", "empty")}
        groups[name] = {"present, right": values["present"][right],
                        "present, wrong": values["present"][~right],
                        "absent": values["absent"], "empty": values["empty"]}
    print("\n| score | group | n | min | 5% | 25% | median | 75% | 95% | max |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, by_group in groups.items():
        for group, values in by_group.items():
            if len(values):
                q = np.quantile(values, [0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0])
                print(f"| {name} | {group} | {len(values)} | "
                      + " | ".join(f"{x:.3f}" for x in q) + " |")
    evidence = groups["evidence"]
    print("\n| --min-score (evidence) | right kept | wrong refused | absent refused "
          "| empty refused |")
    print("| --- | --- | --- | --- | --- |")
    for t in THRESHOLDS:
        kept = _share(evidence["present, right"] >= t)
        refused = [_share(evidence[g] < t) for g in ("present, wrong", "absent", "empty")]
        print(f"| {t:g}{' (default)' if t == MIN_SCORE else ''} | {kept:.2f} | "
              + " | ".join(f"{r:.2f}" for r in refused) + " |")


if __name__ == "__main__":
    main()
