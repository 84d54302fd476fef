"""`rgb2cad demo`: the whole method on the built-in objects within a time budget.

Renders the built-in objects (depth grid and randomised colour views), trains the default
model for what the budget leaves, exports the repositories, and evaluates on held-out colour
views (other cameras and looks, known poses) beside the template and random baselines.
A rerun reuses the cache and, when its settings match, the trained model.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from rgb2cad.pipeline.appearance import RGBDConfig
from rgb2cad.pipeline.builtin_objects import write_builtin_objects
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render_config import RenderConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    minutes: float = 15.0  # the whole demo, rendering to report
    objects: tuple[str, ...] = ()  # built-in object names; () = all
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)
    rgbd_views: int = 40  # training colour views per object
    test_views: int = 12  # held-out colour views per object
    rgbd_samples: int = 16
    backbone: str = "efficientnet-lite0"
    batch: int = 4
    size: int = 224
    workers: int = 2
    min_steps: int = 20
    max_steps: int = 5000
    # Kept for export, evaluation (about 1.4 s an image: the edge search and templates) and
    # the report; measured 124-172 s for the 108 held-out views at 1 s an image, and a margin.
    reserve_s: float = 250.0


def _step_seconds(cache: Path, work: Path, train_config) -> float:
    """Seconds per training step, measured on joint steps (the dearest phase) after the first
    few, which warm up the allocator and the data loader and run slower."""
    from rgb2cad.model.train import train

    probe = work / "probe"
    shutil.rmtree(probe, ignore_errors=True)
    config = dataclasses.replace(train_config, mode="joint", steps=7, checkpoint_every=1000)
    train(cache, probe, config, progress=False)
    records = [json.loads(line) for line in (probe / "log.jsonl").read_text().splitlines()]
    shutil.rmtree(probe, ignore_errors=True)
    warm = records[3:]
    return (warm[-1]["seconds"] - warm[0]["seconds"]) / (len(warm) - 1)


def run_demo(out_dir: Path, config: DemoConfig = DemoConfig(), progress: bool = True,
             echo=print) -> dict:
    """Run every stage into out_dir; returns the metrics summary."""
    from rgb2cad.cache.repository import read_repository
    from rgb2cad.model.checkpoint import MODEL_NAME, load_model
    from rgb2cad.model.network import NetworkConfig
    from rgb2cad.model.train import TrainConfig, plot_losses, train
    from rgb2cad.pipeline.datasets import load_views, write_views_dataset
    from rgb2cad.pipeline.estimate import EstimateConfig
    from rgb2cad.pipeline.evaluate import markdown_table, run_evaluation, tables, write_outputs
    from rgb2cad.pipeline.export import export_repository
    from rgb2cad.pipeline.report import write_report

    start = time.perf_counter()
    out_dir = Path(out_dir)
    cad = write_builtin_objects(out_dir / "cad", list(config.objects) or None)
    options = RenderOptions(progress=progress)
    echo(f"[1/5] rendering the built-in objects into {out_dir / 'cache'}")
    rgbd = RGBDConfig(views=config.rgbd_views, size=config.render.size,
                      fov_deg=config.render.fov_deg, samples=config.rgbd_samples, seed=0)
    render_cache(cad, out_dir / "cache", config.render, options, rgbd=rgbd)
    # Held-out colour views: another seed gives other cameras, materials, lights and clutter.
    # Their cache needs no depth grid of its own: a token one of two views.
    token = RenderConfig(az_step_deg=180.0, el_step_deg=90.0, size=32, distance_factors=(1.2,))
    test_rgbd = dataclasses.replace(rgbd, views=config.test_views, seed=1)
    render_cache(cad, out_dir / "test_cache", token, options, rgbd=test_rgbd)
    views = write_views_dataset(out_dir / "test_cache", out_dir / "test_views")

    run = out_dir / "run"
    train_config = TrainConfig(batch=config.batch, size=config.size, workers=config.workers,
                               network=NetworkConfig(backbone=config.backbone))
    reuse = False
    if (run / MODEL_NAME).is_file():
        previous = load_model(run).train_config
        wanted = json.loads(train_config.to_json())
        reuse = {k: v for k, v in previous.items() if k != "steps"} == \
            {k: v for k, v in wanted.items() if k != "steps"}
    if reuse:
        echo(f"[2/5] reusing the trained model in {run}")
    else:
        per_step = _step_seconds(out_dir / "cache", out_dir, train_config)
        # After the probe, which takes its own time from the budget.
        budget = config.minutes * 60 - (time.perf_counter() - start) - config.reserve_s
        # Measured on the 2-core machine: a step of the depth phase costs about 0.7 of a joint
        # step (two branches learn), a step of the transfer phase about 0.46 (one learns).
        depth, transfer, joint = (p / sum(train_config.phases) for p in train_config.phases)
        mean_step = per_step * (0.7 * depth + 0.46 * transfer + joint)
        # No margin: the probe's joint steps run some 10% slower than the run's, and the time
        # limit below stops a slower run anyway, at the cost of the end of the last phase.
        steps = int(min(config.max_steps, max(config.min_steps, budget / mean_step)))
        echo(f"[2/5] training {steps} steps (about {mean_step:.2f} s/step, {budget / 60:.1f} min "
             "left for training)")
        shutil.rmtree(run, ignore_errors=True)
        # The budget is enforced too: a slower machine stops early, in the last phase.
        train(out_dir / "cache", run, dataclasses.replace(train_config, steps=steps),
              progress=progress, max_seconds=max(budget, 30.0))
    echo("[3/5] exporting the descriptor repositories")
    repo_path = out_dir / "repository.h5"
    if not reuse and repo_path.exists():
        repo_path.unlink()
    export_repository(out_dir / "cache", run, repo_path, progress=progress)
    echo("[4/5] estimating poses in the held-out colour views")
    model = load_model(run)
    repos = read_repository(repo_path)
    results = run_evaluation(load_views(views), repos, model, ("ours", "template", "random"),
                             EstimateConfig(), progress=progress)
    summary = tables(results)
    write_outputs(out_dir / "evaluation", results, summary)
    echo("[5/5] writing the report")
    report = out_dir / "report"
    report.mkdir(parents=True, exist_ok=True)
    plot_losses(run / "log.jsonl", report / "losses.png")
    page = write_report(report, summary, results, repos, title="rgb2cad demo: held-out views",
                        extra_images={"training losses": "losses.png"})
    echo(markdown_table(summary))
    echo(f"report: {page}  ({(time.perf_counter() - start) / 60:.1f} min)")
    return summary
