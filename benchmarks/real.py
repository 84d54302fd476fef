"""Accuracy on real photographs: the README's flow on the real development set (LM-O).

    python benchmarks/real.py [--data ../shared/data/real/lmo-dev] [--out real-bench] \
        [--steps 700] [--rgbd-views 40] [--every 2] [--workers 2] \
        [--variant 'no-templates={"templates__candidates": 0}']

Renders the data set's `models/` as the catalogue (so the ids match), trains the default
network for --steps steps (the README's flow; OUT/run is reused when it exists), exports the
repository and evaluates on the photos with the ground-truth visible boxes: instances at
least half visible (the headline figure) and at least 0.1 visible (as BOP counts), every
--every-th photo. Prints, per object and overall, the paper's Az., El., Pl. accuracy,
Acc_pi/6 and MedErr and the same up to the models' symmetries, for ours, the template
baseline and random, side by side; each --variant (a name and a JSON object of
EstimateConfig.replace overrides) adds an `ours` row set evaluated on the same instances.
No photo's pose, box or mask reaches training: the photos are only evaluated.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from rgb2cad.cache.repository import read_repository
from rgb2cad.model.checkpoint import MODEL_NAME, load_model
from rgb2cad.model.train import TrainConfig, train
from rgb2cad.pipeline.datasets import load_bop, select_instances
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.evaluate import markdown_table, run_evaluation, tables
from rgb2cad.pipeline.export import export_repository
from rgb2cad.pipeline.render import RenderConfig, RenderOptions, RGBDConfig, render_cache

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "lmo-dev"


def prepare(models: Path, out: Path, steps: int, rgbd_views: int,
            render: RenderConfig | None = None) -> dict[str, float]:
    """Render the CAD folder `models`, train and export into out (each skipped where done);
    seconds per stage. `render` defaults to RenderConfig()."""
    seconds = {}
    start = time.perf_counter()
    render = render or RenderConfig()
    # The colour views' up axis is the grid's, as `rgb2cad render --up-axis` sets both.
    summary = render_cache(models, out / "cache", render, RenderOptions(progress=False),
                           rgbd=RGBDConfig(views=rgbd_views, up_axis=render.up_axis))
    if not summary.ok:
        raise SystemExit(f"rendering failed: {summary.failed}")
    seconds["render"] = time.perf_counter() - start
    start = time.perf_counter()
    if not (out / "run" / MODEL_NAME).is_file():
        train(out / "cache", out / "run", TrainConfig(steps=steps), progress=True)
    seconds["train"] = time.perf_counter() - start
    start = time.perf_counter()
    export_repository(out / "cache", out / "run", out / "repository.h5", progress=False)
    seconds["export"] = time.perf_counter() - start
    return seconds


def flow_parser(description: str, every: int) -> argparse.ArgumentParser:
    """The options of the README's flow on a real set and of its evaluation, which
    benchmarks/bop.py shares."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--data", type=Path, default=SHARED)
    parser.add_argument("--out", type=Path, default=Path("real-bench"))
    parser.add_argument("--steps", type=int, default=700)
    parser.add_argument("--rgbd-views", type=int, default=40)
    parser.add_argument("--every", type=int, default=every)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--variant", action="append", default=[],
                        help="NAME=JSON of EstimateConfig.replace overrides: an `ours` row "
                             "set with them (repeatable)")
    parser.add_argument("--baselines", action=argparse.BooleanOptionalAction, default=True)
    return parser


def prepared(args, models: str = "models", render: RenderConfig | None = None,
             load=load_bop) -> tuple:
    """The flow of flow_parser's args run (or reused) on the data set's CAD folder `models`
    rendered with `render`, and loaded: the repositories, the model, the data set's
    instances and models folder (`load`), and the variants [(name, overrides)], plain `ours`
    first."""
    logging.basicConfig(level=logging.ERROR)
    seconds = prepare(args.data / models, args.out, args.steps, args.rgbd_views, render)
    print(f"{args.data}: render {seconds['render']:.0f} s, train {seconds['train']:.0f} s "
          f"({args.steps} steps), export {seconds['export']:.0f} s")
    repos, model = read_repository(args.out / "repository.h5"), load_model(args.out / "run")
    instances, models_dir = load(args.data)
    variants = [("ours", {})] + [(name, json.loads(text or "{}")) for name, _, text in
                                 (v.partition("=") for v in args.variant)]
    return repos, model, instances, models_dir, variants


def run_variants(chosen, repos, model, variants, args):
    """Per variant (name, its results {method: rows}, seconds an instance): `ours` with the
    variant's overrides, and for plain `ours` the baselines beside it (args.baselines)."""
    for name, overrides in variants:
        start = time.perf_counter()
        methods = ("ours", "template", "random") if name == "ours" and args.baselines \
            else ("ours",)
        results = run_evaluation(chosen, repos, model, methods,
                                 EstimateConfig().replace(**overrides), progress=True,
                                 workers=args.workers)
        yield name, results, (time.perf_counter() - start) / max(len(chosen), 1)


def main() -> None:
    parser = flow_parser(__doc__.splitlines()[0], every=2)
    parser.add_argument("--visib", type=float, nargs="+", default=[0.5, 0.1])
    args = parser.parse_args()
    repos, model, instances, _, variants = prepared(args)
    for visib in args.visib:
        chosen = select_instances(instances, visib, args.every)
        summary = {}
        for name, results, per in run_variants(chosen, repos, model, variants, args):
            for method, table in tables(results).items():
                summary[name if method == "ours" else method] = table
            overall = summary[name]["overall"]
            print(f"{name}: Acc_pi/6 {overall['acc_pi6']:.3f} (sym {overall['acc_pi6_sym']:.3f}),"
                  f" MedErr {overall['med_err']:.2f}; {per:.2f} s per instance "
                  f"({args.workers} workers)", flush=True)
        print(f"\nvisib_fract >= {visib}, every {args.every}. photo: {len(chosen)} instances "
              f"of {len({i.image for i in chosen})} photos")
        print(markdown_table(summary), flush=True)


if __name__ == "__main__":
    main()
