"""Accuracy of training and estimation variants, side by side on the same held-out views.

    python benchmarks/accuracy.py --cache rgb2cad-demo/cache --views rgb2cad-demo/test_views \
        --out bench-runs --steps 380 \
        --variant 'paper-lr={"lr": 0.001, "cross_view": false}' \
        --variant 'no-cross-view={"cross_view": false}' --variant 'default={}'

Each variant is a name and a JSON object of TrainConfig fields that differ from the defaults
(the backbone, batch and size as `rgb2cad train`'s defaults). Each is trained for --steps
steps into OUT/NAME (an existing OUT/NAME/model.pt is reused), exported, and evaluated on
every --views folder (`rgb2cad.pipeline.datasets.write_views_dataset` layout, e.g. the demo's
test_views): ours with verification, pose search, edge search, region agreement and edge
templates (the default), ours without the region agreement (RegionConfig.power 0),
ours with the edge search's earlier score (the mean agreement,
EdgeConfig.score "mean", no region), ours without the templates (--template-candidates 0),
ours without the edge search (--edge-candidates 0), ours verified without the search
(--search-candidates 0), ours with a single PnP and no verification (the paper's
protocol), the template baseline, and ours on the views' depth (the depth branch: the
upper bound of the RGB transfer). Prints Acc_pi/6 per variant, and
the training seconds (time it on an otherwise idle machine).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from rgb2cad.cache.repository import read_repository
from rgb2cad.model.checkpoint import MODEL_NAME, load_model
from rgb2cad.model.network import NetworkConfig
from rgb2cad.model.objectives import ObjectiveConfig
from rgb2cad.model.train import TrainConfig, train
from rgb2cad.pipeline.datasets import load_views
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.evaluate import run_evaluation, tables
from rgb2cad.pipeline.export import export_repository


def variant_config(overrides: dict, steps: int) -> TrainConfig:
    overrides = dict(overrides)
    network = NetworkConfig(**overrides.pop("network", {}))
    objective = ObjectiveConfig(**overrides.pop("objective", {}))
    return TrainConfig(steps=steps, network=network, objective=objective, **overrides)


def accuracy(views, repos, model, method: str, config: EstimateConfig, modality: str) -> float:
    results = run_evaluation(views, repos, model, (method,), config, progress=False,
                             modality=modality)
    return tables(results)[method]["overall"]["acc_pi6"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--views", type=Path, nargs="+", required=True)
    parser.add_argument("--out", type=Path, default=Path("bench-runs"))
    parser.add_argument("--steps", type=int, default=380)
    parser.add_argument("--variant", action="append", default=[],
                        help="NAME=JSON of TrainConfig overrides (repeatable)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    views = [v for folder in args.views for v in load_views(folder)]
    variants = [v.partition("=") for v in args.variant] or [("default", "=", "{}")]
    print(f"{len(views)} held-out views, {args.steps} steps per variant; Acc_pi/6")
    print("| variant | train s | ours RGB | ours RGB, no region | ours RGB, mean edge score "
          "| ours RGB, no templates | ours RGB, no edges | ours RGB, no search "
          "| ours RGB, single PnP | template RGB | ours depth |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, _, text in variants:
        run = args.out / name
        seconds = 0.0
        if not (run / MODEL_NAME).is_file():
            start = time.perf_counter()
            train(args.cache, run, variant_config(json.loads(text or "{}"), args.steps),
                  progress=False)
            seconds = time.perf_counter() - start
        repo_path = run / "repository.h5"
        export_repository(args.cache, run, repo_path, progress=False)
        repos, model = read_repository(repo_path), load_model(run)
        default = EstimateConfig()
        plain = default.replace(matching__view_hypotheses=0, verify__enabled=False)
        no_search = default.replace(search__candidates=0)
        no_edges = default.replace(edges__candidates=0)
        no_templates = default.replace(templates__candidates=0)
        no_region = default.replace(region__power=0.0)
        mean_score = default.replace(edges__score="mean", region__power=0.0)
        row = [accuracy(views, repos, model, "ours", EstimateConfig(), "rgb"),
               accuracy(views, repos, model, "ours", no_region, "rgb"),
               accuracy(views, repos, model, "ours", mean_score, "rgb"),
               accuracy(views, repos, model, "ours", no_templates, "rgb"),
               accuracy(views, repos, model, "ours", no_edges, "rgb"),
               accuracy(views, repos, model, "ours", no_search, "rgb"),
               accuracy(views, repos, model, "ours", plain, "rgb"),
               accuracy(views, repos, model, "template", EstimateConfig(), "rgb"),
               accuracy(views, repos, model, "ours", EstimateConfig(), "depth")]
        print(f"| {name} | {seconds:.0f} | " + " | ".join(f"{a:.3f}" for a in row) + " |",
              flush=True)


if __name__ == "__main__":
    main()
