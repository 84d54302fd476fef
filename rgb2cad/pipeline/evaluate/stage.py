"""The `evaluate` stage: an annotated data set in, the paper's tables and files out."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from rgb2cad.cache.atomic import write_text_atomic
from rgb2cad.cache.repository import read_repository
from rgb2cad.model.checkpoint import load_model
from rgb2cad.pipeline.datasets import (
    DatasetError,
    load_dataset,
    select_instances,
    select_untruncated,
)
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.evaluate.bop import BopProtocol
from rgb2cad.pipeline.evaluate.report import write_report
from rgb2cad.pipeline.evaluate.run import METHODS, run_evaluation
from rgb2cad.pipeline.evaluate.tables import all_tables, tables, write_outputs


@dataclass(frozen=True)
class EvaluateConfig:
    methods: tuple[str, ...] = METHODS  # side by side
    group_by: str = "object"  # or "category"
    modality: str = "rgb"  # "depth": the depth branch on the data set's depth images
    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    device: str = "cpu"
    seed: int = 0  # of the random baseline
    min_visib: float = 0.0  # instances at least this visible (BOP's visib_fract)
    every: int = 1  # every n-th image of the data set
    # Instances whose annotated object lies at most this share outside the photo
    # (datasets.outside_fractions, its silhouette at the annotated pose); 1 keeps all. Pix3D
    # leaves truncation unknown in photos outside its clean list.
    max_outside: float = 1.0
    workers: int = 1  # processes (or with `ray`, Ray actors) sharing the images
    ray: str | None = None  # "auto" or a Ray cluster's address: the workers are Ray actors
    ray_cpus: int = 1  # CPUs each Ray actor declares (torch's threads)
    report_title: str = "rgb2cad evaluation"
    # BOP's protocol (pipeline.evaluate.bop): a target list estimates exactly its targets,
    # from a detector's output where `detections` names one, else from the annotated boxes,
    # and adds AR_MSSD and AR_MSPD to the tables. min_visib does not apply then.
    targets: str | None = None
    detections: str | None = None


@dataclass
class EvaluateSummary:
    tables: dict  # {method: {group: summary, ..., "overall": summary}} (evaluate.tables)
    markdown: str  # the paper's table (and BOP's, with targets)
    instances: int  # evaluated per method
    report: Path | None = None  # the HTML page, where one was asked for
    # With targets: {method: {object: {targets, ar_mssd, ar_mspd, ar_mean}, "overall": ...}}
    bop: dict | None = None


def evaluate(dataset_spec: str, run_dir: Path, repo_path: Path, out_dir: Path,
             config: EvaluateConfig = EvaluateConfig(), report_dir: Path | None = None,
             progress: bool = True, extra_images: dict[str, str] | None = None
             ) -> EvaluateSummary:
    """Every method on every instance of the data set (`bop:DIR`, `pix3d:DIR` or
    `views:DIR`) with its ground-truth boxes; writes metrics.json, metrics.md, results.json,
    bop_<method>.csv and config.json into out_dir, and with report_dir an HTML page with
    every overlay (and `extra_images`, {caption: file in report_dir}). Raises DatasetError
    for a data set with no instances."""
    every_instance, models = load_dataset(dataset_spec)
    if config.targets is not None:
        protocol = BopProtocol.load(dataset_spec, every_instance, models, config)
        instances = protocol.requests
    else:
        protocol = None
        instances = select_instances(every_instance, config.min_visib, config.every)
        if config.max_outside < 1.0 and models is not None:
            instances = select_untruncated(instances, models, config.max_outside)
    if not instances:
        raise DatasetError(f"{dataset_spec}: no annotated instances found (or none left by "
                           "--min-visib, --max-outside, --every or the targets)")
    model = load_model(run_dir, config.device)
    repos = read_repository(repo_path)
    results = run_evaluation(instances, repos, model, config.methods, config.estimate,
                             progress=progress, seed=config.seed, modality=config.modality,
                             workers=config.workers, ray=config.ray,
                             ray_cpus=config.ray_cpus)
    summary = tables(results, config.group_by)
    bop = None if protocol is None else {m: protocol.scores(rows) for m, rows in results.items()}
    out_dir = Path(out_dir)
    write_outputs(out_dir, results, summary, bop)
    write_text_atomic(out_dir / "config.json", json.dumps(
        {"dataset": dataset_spec, "model": str(run_dir), "repository": str(repo_path),
         "evaluate": {k: v for k, v in vars(config).items() if k != "estimate"},
         "estimate": json.loads(config.estimate.to_json())}, indent=1) + "\n")
    page = None
    if report_dir is not None:
        page = write_report(report_dir, summary, results, repos, title=config.report_title,
                            extra_images=extra_images or {})
    return EvaluateSummary(summary, all_tables(summary, bop),
                           len(next(iter(results.values()), [])), page, bop)
