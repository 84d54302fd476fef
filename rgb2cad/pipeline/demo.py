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
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from rgb2cad.errors import one_line
from rgb2cad.model.checkpoint import MODEL_NAME, load_model
from rgb2cad.model.network import NetworkConfig
from rgb2cad.model.plots import plot_losses
from rgb2cad.model.train import TrainConfig, train
from rgb2cad.pipeline.datasets import write_views_dataset
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.evaluate import EvaluateConfig, evaluate
from rgb2cad.pipeline.export import export_repository
from rgb2cad.pipeline.render import RenderConfig, RenderOptions, RGBDConfig, render_cache
from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects

log = logging.getLogger(__name__)

STAGES = ("rendering", "training", "exporting", "estimating poses in the held-out views",
          "writing the report")


class DemoError(RuntimeError):
    """A stage of the demo failed; the message names the stage, the error and the fix."""


@contextmanager
def _stage(number: int) -> Iterator[None]:
    """Any error of stage number (1-based, of STAGES) as one DemoError line: a user should
    not read a traceback after minutes of work (it is logged at debug level, `-v`)."""
    where = f"demo stage {number}/{len(STAGES)} ({STAGES[number - 1]})"
    try:
        yield
    except Exception as exc:
        log.debug("%s failed", where, exc_info=True)
        # The stages' own errors (InputError is a ValueError) name the file and the fix.
        raise DemoError(one_line(exc, f"{where} failed", (ValueError, RuntimeError,
                                                          FileNotFoundError), "demo")) from exc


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
    estimate: EstimateConfig = dataclasses.field(default_factory=EstimateConfig)


def _step_seconds(cache: Path, work: Path, train_config) -> float:
    """Seconds per training step, measured on joint steps (the dearest phase) after the first
    few, which warm up the allocator and the data loader and run slower."""
    probe = work / "probe"
    shutil.rmtree(probe, ignore_errors=True)
    config = dataclasses.replace(train_config, mode="joint", steps=7, checkpoint_every=1000)
    train(cache, probe, config, progress=False)
    records = [json.loads(line) for line in (probe / "log.jsonl").read_text().splitlines()]
    shutil.rmtree(probe, ignore_errors=True)
    warm = records[3:]
    return (warm[-1]["seconds"] - warm[0]["seconds"]) / (len(warm) - 1)


@dataclass
class DemoSummary:
    tables: dict  # {method: {object: summary, ..., "overall": summary}} (evaluate.tables)
    markdown: str  # the paper's table
    steps: int  # training steps of the model evaluated
    report: Path  # the HTML page
    minutes: float


def _render(out_dir: Path, config: DemoConfig, progress: bool) -> Path:
    """The built-in objects' depth grid and colour views, and the held-out views as a
    `views` data set (returned)."""
    cad = write_builtin_objects(out_dir / "cad", list(config.objects) or None)
    options = RenderOptions(progress=progress)
    rgbd = RGBDConfig(views=config.rgbd_views, size=config.render.size,
                      fov_deg=config.render.fov_deg, samples=config.rgbd_samples, seed=0)
    render_cache(cad, out_dir / "cache", config.render, options, rgbd=rgbd)
    # Held-out colour views: another seed gives other cameras, materials, lights and clutter.
    # Their cache needs no depth grid of its own: a token one of two views.
    token = RenderConfig(az_step_deg=180.0, el_step_deg=90.0, size=32, distance_factors=(1.2,))
    test_rgbd = dataclasses.replace(rgbd, views=config.test_views, seed=1)
    render_cache(cad, out_dir / "test_cache", token, options, rgbd=test_rgbd)
    return write_views_dataset(out_dir / "test_cache", out_dir / "test_views")


def _reusable(run: Path, train_config: TrainConfig) -> bool:
    """Whether run holds a model trained with these settings (its length aside)."""
    if not (run / MODEL_NAME).is_file():
        return False
    previous = load_model(run).train_config
    wanted = json.loads(train_config.to_json())
    return ({k: v for k, v in previous.items() if k != "steps"}
            == {k: v for k, v in wanted.items() if k != "steps"})


def _train(out_dir: Path, run: Path, train_config: TrainConfig, config: DemoConfig,
           start: float, progress: bool, echo) -> None:
    """Train for what the budget leaves after rendering and the reserve."""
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


def run_demo(out_dir: Path, config: DemoConfig = DemoConfig(), progress: bool = True,
             echo=print) -> DemoSummary:
    """Run every stage into out_dir: render, train, export, evaluate, report."""
    start = time.perf_counter()
    out_dir = Path(out_dir)
    echo(f"[1/5] rendering the built-in objects into {out_dir / 'cache'}")
    with _stage(1):
        views = _render(out_dir, config, progress)
    run = out_dir / "run"
    train_config = TrainConfig(batch=config.batch, size=config.size, workers=config.workers,
                               network=NetworkConfig(backbone=config.backbone))
    with _stage(2):
        reuse = _reusable(run, train_config)
        if reuse:
            echo(f"[2/5] reusing the trained model in {run}")
        else:
            _train(out_dir, run, train_config, config, start, progress, echo)
    echo("[3/5] exporting the descriptor repositories")
    repo_path = out_dir / "repository.h5"
    with _stage(3):
        if not reuse and repo_path.exists():
            repo_path.unlink()
        export_repository(out_dir / "cache", run, repo_path, progress=progress)
    echo("[4/5] estimating poses in the held-out colour views")
    report = out_dir / "report"
    with _stage(4):
        report.mkdir(parents=True, exist_ok=True)
        plot_losses(run / "log.jsonl", report / "losses.png")
        result = evaluate(f"views:{views}", run, repo_path, out_dir / "evaluation",
                          EvaluateConfig(report_title="rgb2cad demo: held-out views",
                                         estimate=config.estimate), report,
                          progress, extra_images={"training losses": "losses.png"})
    echo("[5/5] the report is written")
    echo(result.markdown)
    minutes = (time.perf_counter() - start) / 60
    echo(f"report: {result.report}  ({minutes:.1f} min)")
    steps = sum(1 for _ in (run / "log.jsonl").open())
    return DemoSummary(result.tables, result.markdown, steps, result.report, minutes)
