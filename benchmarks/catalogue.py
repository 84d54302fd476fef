"""Accuracy on real photographs against catalogue size and training steps (LM-O dev).

    python benchmarks/catalogue.py [--out catalogue-bench] [--full real-bench] \
        [--catalogues 8 22] [--steps 700 1400 2800] [--init RUN --init-steps 700] \
        [--data ../shared/data/real/lmo-dev]

Catalogue 8 is the data set's 8 models; catalogue 22 adds the 3 YCB-V models of ../shared,
the demo's 9 built-in objects and the 2 Pix3D sample beds (turned from y up to z up, so that
one render grid serves the catalogue; Pix3D dev's 41 models and shapenet-mix's 35 would make
larger ones). For each catalogue and each --steps, the README's flow
(`render --rgbd-views 40`, `train --steps N`, `export`; each reused where done, the 8 models'
renders linked from FULL's cache when it has them), then the data set's instances at least
half visible with their annotated boxes: every 2nd photo (166 on lmo-dev) and every photo
(318). Prints one row per run: training seconds, Acc_pi/6 of both sets, MedErr, the symmetric
accuracy and the depth error; with --init, a row of catalogue 22 fine-tuned from RUN (a model
of catalogue 8, `train --init`). Only the 8 LM-O objects are evaluated (the photos show no
other); the other models change what the network is trained on. No photo's pose, box or mask
reaches training.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import numpy as np
from real import SHARED

from rgb2cad.cache.repository import read_repository
from rgb2cad.model.checkpoint import MODEL_NAME, load_model
from rgb2cad.model.train import TrainConfig, train
from rgb2cad.pipeline.datasets import load_bop, select_instances
from rgb2cad.pipeline.estimate import EstimateConfig
from rgb2cad.pipeline.evaluate import run_evaluation, tables
from rgb2cad.pipeline.export import export_repository
from rgb2cad.pipeline.render import RenderConfig, RenderOptions, RGBDConfig, render_cache
from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects

REAL = SHARED.parent
PIX3D_BEDS = ("IKEA_MALM_2", "IKEA_MALM_3")


def link(target: Path, at: Path) -> None:
    """A symbolic link at `at` to `target`, unless one is there."""
    if not at.exists():
        os.symlink(target.resolve(), at)


def catalogue_folder(size: int, data: Path, folder: Path) -> Path:
    """The CAD folder of catalogue `size` (8 or 22), written into `folder`."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    for ply in sorted((data / "models").glob("obj_*.ply")):
        link(ply, folder / ply.name)
    if size == 8:
        return folder
    if size != 22:
        raise SystemExit(f"--catalogues: 8 or 22, got {size}")
    for ply in sorted((REAL / "ycbv" / "models").glob("obj_*.ply")):
        link(ply, folder / f"ycbv_{ply.name}")  # LM-O has its own obj_000005
    write_builtin_objects(folder)
    y_up_to_z_up = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    for name in PIX3D_BEDS:
        path = folder / f"pix3d_{name}.ply"
        if not path.exists():
            obj = REAL / "pix3d-sample" / "model" / "bed" / name / "model.obj"
            mesh = trimesh.load(obj, force="mesh")
            mesh.apply_transform(y_up_to_z_up)
            path.write_bytes(mesh.export(file_type="ply"))
    return folder


def rendered(models: Path, cache: Path, sources: list[Path | None], rgbd_views: int = 40,
             progress: bool = True) -> float:
    """Render `models` into `cache`, the shards of the benchmark folders `sources` (their
    cache/) hard-linked in first, which rendering then finds done; seconds."""
    for sub in ("shards", "rgbd"):
        (cache / sub).mkdir(parents=True, exist_ok=True)
        for source in filter(None, sources):
            for shard in (source / "cache" / sub).glob("*.h5"):
                if not (cache / sub / shard.name).exists():
                    os.link(shard, cache / sub / shard.name)
    start = time.perf_counter()
    summary = render_cache(models, cache, RenderConfig(), RenderOptions(progress=progress),
                           rgbd=RGBDConfig(views=rgbd_views))
    if not summary.ok:
        raise SystemExit(f"rendering failed: {summary.failed}")
    return time.perf_counter() - start


def trained(cache: Path, run: Path, config: TrainConfig) -> float:
    """Train `run` (reused where done); its training seconds, from its log."""
    if not (run / MODEL_NAME).is_file():
        train(cache, run, config, progress=True)
    lines = (run / "log.jsonl").read_text().splitlines()
    return json.loads(lines[-1])["seconds"]


def evaluated(cache: Path, run: Path, repo: Path, chosen: list, workers: int) -> list:
    """The run's repository exported (reused where done) and the instances estimated."""
    if not repo.is_file():
        export_repository(cache, run, repo, progress=False)
    return run_evaluation(chosen, read_repository(repo), load_model(run), ("ours",),
                          EstimateConfig(), progress=False, workers=workers)["ours"]


def row(label: str, train_s: float, rows: list, halves: set) -> str:
    """A table row of the evaluated rows (all instances, and those of every 2nd photo)."""
    whole = tables({"ours": rows})["ours"]["overall"]
    half = tables({"ours": [r for r in rows if r.instance.image in halves]})["ours"]["overall"]
    depth_err = whole.get("med_depth_err") or float("nan")
    return (f"| {label} | {train_s:.0f} | {half['acc_pi6']:.2f} | {whole['acc_pi6']:.2f} | "
            f"{whole['med_err']:.3f} | {whole['acc_pi6_sym']:.2f} | {depth_err:.1%} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=SHARED)
    parser.add_argument("--out", type=Path, default=Path("catalogue-bench"))
    parser.add_argument("--full", type=Path, default=None,
                        help="the out folder of benchmarks/real.py: its renders are linked, "
                             "and its model serves catalogue 8 at its own steps")
    parser.add_argument("--catalogues", type=int, nargs="+", default=[8, 22])
    parser.add_argument("--steps", type=int, nargs="*", default=[700, 1400, 2800])
    parser.add_argument("--init", type=Path, default=None,
                        help="a trained run (of catalogue 8) that each larger catalogue is "
                             "also fine-tuned from (train --init) for --init-steps steps")
    parser.add_argument("--init-steps", type=int, default=700)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    instances, _ = load_bop(args.data)
    chosen = select_instances(instances, 0.5, 1)
    halves = {i.image for i in select_instances(instances, 0.5, 2)}
    print("| catalogue | steps | training (s) | Acc_pi/6, every 2nd photo "
          f"({sum(i.image in halves for i in chosen)}) | Acc_pi/6, all ({len(chosen)}) | "
          "MedErr (all) | Acc_pi/6 sym (all) | depth err (all) |", flush=True)
    for size in args.catalogues:
        folder = args.out / f"catalogue-{size}"
        models = catalogue_folder(size, args.data, folder / "models")
        seconds = rendered(models, folder / "cache", [args.full])
        print(f"catalogue {size}: {len(list(models.iterdir()))} models, render {seconds:.0f} s",
              flush=True)
        for steps in args.steps:
            run, repo = folder / f"run-{steps}", folder / f"repository-{steps}.h5"
            reuse = args.full is not None and size == 8 and (args.full / "run").is_dir() and \
                json.loads((args.full / "run" / "config.json").read_text())["steps"] == steps
            if reuse:
                run, repo = args.full / "run", args.full / "repository.h5"
            train_s = trained(folder / "cache", run, TrainConfig(steps=steps))
            rows = evaluated(folder / "cache", run, repo, chosen, args.workers)
            print(row(f"{size} | {steps}", train_s, rows, halves), flush=True)
        if args.init is not None and size != 8:
            # The grown catalogue fine-tuned from a model of a smaller one (train --init).
            name = f"init-{args.init_steps}"
            train_s = trained(folder / "cache", folder / f"run-{name}",
                              TrainConfig(steps=args.init_steps, init=str(args.init)))
            rows = evaluated(folder / "cache", folder / f"run-{name}",
                             folder / f"repository-{name}.h5", chosen, args.workers)
            print(row(f"{size} | {args.init} + {args.init_steps}", train_s, rows, halves),
                  flush=True)


if __name__ == "__main__":
    main()
