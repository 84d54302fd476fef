"""Render-stage speed: views/s of `render_cache` and its overhead over a bare Cycles loop.

    python benchmarks/render.py [--faces 20000] [--workers 1 2] [--large]

For each worker count it renders the default grid (792 views at 224 px) of one mesh of about
`--faces` faces through the whole stage (processes, EXR reading, HDF5 packing), then times a
bare loop of Cycles render calls of the same scene and settings in one Blender process (no
packing, no process management), and prints views/s and the ratio stage / bare loop. With
`--large` it also renders a 1.3M-face mesh through the stage. Targets on a 2-core machine:
at least 30 views/s and a ratio of at most 1.3.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from rgb2cad.pipeline.meshes import load_mesh
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render.config import RenderConfig
from rgb2cad.pipeline.render.jobs import depth_plan, write_job_dir


def bumpy_mesh(faces: int) -> trimesh.Trimesh:
    """An asymmetric closed mesh of about `faces` faces (a squashed, dented icosphere)."""
    subdivisions = max(1, int(round(np.log(faces / 20) / np.log(4))))
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = mesh.vertices * [0.3, 0.2, 0.12]
    v *= 1.0 + 0.15 * np.sin(7 * v[:, :1] / 0.3) * np.cos(5 * v[:, 1:2] / 0.2)
    return trimesh.Trimesh(v, mesh.faces, process=False)


def bare_loop_seconds(mesh_path: Path, config: RenderConfig, threads: int, work: Path,
                      parallel: int) -> float:
    """Wall time of `parallel` bare loops side by side, timed inside Blender: render calls
    only (no start-up, no packing, no process management)."""
    mesh = load_mesh(mesh_path)
    plan = depth_plan(config, mesh)
    procs = []
    for i in range(parallel):
        write_job_dir(work / str(i), "bench", mesh, plan, threads)
        procs.append(subprocess.Popen([sys.executable, "-m", "rgb2cad.worker.blender",
                                       "--bare-loop", str(work / str(i))],
                                      stdout=subprocess.PIPE, text=True))
    seconds = [float(p.communicate()[0].split("BARE_LOOP_SECONDS")[1]) for p in procs]
    return max(seconds)


def stage_seconds(cad_dir: Path, config: RenderConfig, workers: int, out: Path) -> float:
    start = time.perf_counter()
    summary = render_cache(cad_dir, out, config, RenderOptions(workers=workers, progress=False))
    assert summary.ok, summary.failed
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--faces", type=int, default=20000)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--large", action="store_true", help="also a 1.3M-face mesh")
    parser.add_argument("--repeat", type=int, default=2,
                        help="alternate stage and bare loop this often; report the best of each")
    args = parser.parse_args()
    config = RenderConfig()
    n = config.num_views()
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"{cores} cores; default grid: {n} views at {config.size} px")
        for workers in args.workers:
            # `workers` objects, so that every worker has one to render.
            cad_dir = tmp / f"cad{workers}"
            cad_dir.mkdir()
            for i in range(workers):
                mesh = bumpy_mesh(args.faces)
                mesh.vertices *= 1.0 + 0.01 * i  # distinct bytes: distinct shards
                mesh.export(cad_dir / f"bumpy{i}.ply")
            faces = len(trimesh.load(cad_dir / "bumpy0.ply").faces)
            threads = max(1, cores // workers)
            stage, bare = float("inf"), float("inf")
            for r in range(args.repeat):  # this machine is noisy: alternate, keep the best
                stage = min(stage, stage_seconds(cad_dir, config, workers,
                                                 tmp / f"cache{workers}-{r}"))
                bare = min(bare, bare_loop_seconds(cad_dir / "bumpy0.ply", config, threads,
                                                   tmp / "bare", workers))
            views = n * workers
            print(f"workers={workers} faces={faces}: stage {views / stage:.1f} views/s "
                  f"({1000 * stage / views:.1f} ms/view); bare loop {views / bare:.1f} views/s "
                  f"({workers} loop(s) of {threads} thread(s) side by side); "
                  f"ratio stage/bare {stage / bare:.2f}")
        if args.large:
            cad_dir = tmp / "large"
            cad_dir.mkdir()
            bumpy_mesh(1_300_000).export(cad_dir / "large.ply")
            faces = len(trimesh.load(cad_dir / "large.ply").faces)
            seconds = stage_seconds(cad_dir, config, 1, tmp / "cache-large")
            print(f"large mesh, {faces} faces: {seconds:.1f} s for {n} views through the stage "
                  f"({n / seconds:.1f} views/s, loading and BVH build included)")


if __name__ == "__main__":
    main()
