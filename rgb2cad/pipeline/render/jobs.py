"""Rendering one object in a Blender worker process and packing its EXRs into a shard."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgb2cad.cache.shards import DEPTH, PAIRS, RGBD, ShardKind, ShardMeta, ShardWriter
from rgb2cad.geometry.camera import invert_pose, opencv_from_blender_camera
from rgb2cad.pipeline.meshes import Mesh, load_mesh
from rgb2cad.pipeline.render.appearance import RGBDConfig, rgbd_plan
from rgb2cad.pipeline.render.config import RenderConfig, view_grid
from rgb2cad.pipeline.render.exr import read_exr_depth, read_exr_rgbd
from rgb2cad.worker.protocol import PROGRESS_PREFIX, WORKER_MODULE


def default_worker_argv() -> list[str]:
    return [sys.executable, "-m", WORKER_MODULE]


class RenderError(RuntimeError):
    """Blender failed on one object; the message names the reason."""


@dataclass(frozen=True)
class ObjectJob:
    object_id: str
    mesh_path: str  # relative to the CAD folder
    mesh_sha256: str
    shard_path: Path
    job_dir: Path  # scratch folder, removed afterwards unless keep_exr_dir is set
    keep_exr_dir: Path | None = None


@dataclass(frozen=True)
class ViewPlan:
    """Everything one object's render needs besides the mesh."""

    kind: ShardKind
    config_json: str
    size: int
    K: np.ndarray  # (3, 3)
    cam_from_obj: np.ndarray  # (N, 4, 4)
    arrays: dict  # per-shard arrays written at finish besides K and cam_from_obj
    job_extra: dict  # extra fields of job.json (e.g. the looks of colour views)
    rgb: list | None = None  # pairs: the photo crop of each view, (S, S, 3) uint8


def depth_plan(config: RenderConfig, mesh: Mesh) -> ViewPlan:
    grid = view_grid(config, mesh.bounds)
    return ViewPlan(DEPTH, config.to_json(), config.size, config.K(), grid.cam_from_obj,
                    {"azimuth": grid.azimuth, "elevation": grid.elevation,
                     "distance": grid.distance}, {})


def rgbd_view_plan(config: RGBDConfig, mesh: Mesh, mesh_sha256: str) -> ViewPlan:
    poses, looks = rgbd_plan(config, mesh.bounds, mesh_sha256)
    return ViewPlan(RGBD, config.to_json(), config.size, config.K(), poses, {},
                    {"kind": "rgbd", "samples": config.samples, "views": looks})


def pairs_plan(config_json: str, size: int, K: np.ndarray, cam_from_obj: np.ndarray,
               rgb: list) -> ViewPlan:
    """Depth at given cameras, each with its own K (N, 3, 3), stored with the photo crops."""
    return ViewPlan(PAIRS, config_json, size, K, cam_from_obj, {},
                    {"per_view_K": K.tolist()}, rgb)


def clip_range(cam_from_obj: np.ndarray, bounds: np.ndarray) -> tuple[float, float]:
    """Near and far clip distances that keep the whole mesh between them in every view."""
    radius = 0.5 * float(np.linalg.norm(bounds[1] - bounds[0]))
    centre = bounds.mean(axis=0)
    dist = np.linalg.norm(invert_pose(cam_from_obj)[:, :3, 3] - centre, axis=1)
    near = 0.5 * (float(dist.min()) - radius)
    far = 4.0 * (float(dist.max()) + radius)  # room for the clutter of colour views
    return max(near, 1e-6 * far), far


def _run_worker(
    argv: Sequence[str], job_dir: Path, timeout_s: float, on_view: Callable[[int], None]
) -> None:
    """Run one Blender worker on `job_dir`, calling on_view(i) as each view's EXR is written."""
    stderr_path = job_dir / "blender.log"
    with open(stderr_path, "wb") as stderr:
        proc = subprocess.Popen([*argv, str(job_dir)], stdout=subprocess.PIPE, stderr=stderr,
                                stdin=subprocess.DEVNULL, text=True)
        timed_out = threading.Event()

        def kill() -> None:
            timed_out.set()
            proc.kill()

        timer = threading.Timer(timeout_s, kill)
        timer.start()
        try:
            for line in proc.stdout:
                if line.startswith(PROGRESS_PREFIX):
                    on_view(int(line.split()[1]))
            rc = proc.wait()
        finally:
            timer.cancel()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    if timed_out.is_set():
        raise RenderError(f"Blender timed out after {timeout_s:.0f} s; raise --timeout")
    if rc != 0:
        tail = stderr_path.read_text(errors="replace").strip().splitlines()[-1:] or [""]
        how = f"signal {signal.Signals(-rc).name}" if rc < 0 else f"exit code {rc}"
        raise RenderError(f"Blender crashed ({how}): {tail[0][:200]}")


def write_job_dir(job_dir: Path, object_id: str, mesh: Mesh, plan: ViewPlan, threads: int,
                  exr_codec: str = "NONE") -> None:
    """Write what a Blender worker reads: job.json (camera, settings) and mesh.npz."""
    if job_dir.exists():
        shutil.rmtree(job_dir)
    job_dir.mkdir(parents=True)
    np.savez(job_dir / "mesh.npz", vertices=mesh.vertices.astype(np.float32),
             faces=mesh.faces.astype(np.int32))
    spec = {
        "object_id": object_id,
        "size": plan.size,
        "K": (plan.K[0] if plan.K.ndim == 3 else plan.K).tolist(),
        "world_from_cam_cv": invert_pose(plan.cam_from_obj).tolist(),
        "clip": clip_range(plan.cam_from_obj, mesh.bounds),
        "threads": threads,
        "exr_codec": exr_codec,
        **plan.job_extra,
    }
    (job_dir / "job.json").write_text(json.dumps(spec))


def render_object(
    job: ObjectJob,
    mesh: Mesh,
    plan: ViewPlan,
    *,
    threads: int,
    timeout_s: float,
    on_view: Callable[[], None] = lambda: None,
    worker_argv: Sequence[str] | None = None,
    exr_codec: str = "NONE",
) -> int:
    """Render all views of one object and write its shard; returns the number of views.

    Each view's EXR is packed into the shard as soon as Blender has written it, so packing
    overlaps rendering and scratch space stays small.
    """
    num_views = len(plan.cam_from_obj)
    exr_dir = job.job_dir / "exr"
    try:
        write_job_dir(job.job_dir, job.object_id, mesh, plan, threads, exr_codec)
        job.shard_path.parent.mkdir(parents=True, exist_ok=True)
        with ShardWriter(job.shard_path, plan.kind, num_views, plan.size, plan.size) as writer:

            def pack(i: int) -> None:
                exr = exr_dir / f"view_{i:05d}.exr"
                if plan.kind is RGBD:
                    rgb, depth = read_exr_rgbd(exr)
                    writer.write_view(i, rgb=rgb, depth=depth)
                elif plan.rgb is not None:
                    writer.write_view(i, rgb=plan.rgb[i], depth=read_exr_depth(exr))
                else:
                    writer.write_view(i, depth=read_exr_depth(exr))
                if job.keep_exr_dir is None:
                    exr.unlink()
                on_view()

            _run_worker(worker_argv or default_worker_argv(), job.job_dir, timeout_s, pack)
            result_path = job.job_dir / "result.json"
            if not result_path.exists():
                raise RenderError("Blender exited without writing its result")
            result = json.loads(result_path.read_text())
            # Check the poses Blender rendered with (converted by the one tested function)
            # against the requested ones; store the requested float64 poses, as Blender keeps
            # float32.
            rendered = invert_pose(
                opencv_from_blender_camera(np.asarray(result["world_from_cam_blender"])))
            scale = float(np.abs(plan.cam_from_obj[:, :3, 3]).max())
            if np.abs(rendered - plan.cam_from_obj).max() > 1e-4 * scale + 1e-5:
                raise RenderError("Blender's camera poses differ from the requested ones")
            meta = ShardMeta(plan.kind, job.object_id, job.mesh_path, job.mesh_sha256,
                             plan.config_json, result["blender_version"])
            writer.finish(meta, K=plan.K, cam_from_obj=plan.cam_from_obj, **plan.arrays)
        if job.keep_exr_dir is not None:
            if job.keep_exr_dir.exists():
                shutil.rmtree(job.keep_exr_dir)
            job.keep_exr_dir.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(exr_dir, job.keep_exr_dir)
        return num_views
    finally:
        shutil.rmtree(job.job_dir, ignore_errors=True)


@dataclass(frozen=True)
class ShardTask:
    """One shard to render, complete and picklable: what a thread here or a Ray task on
    another machine runs (run_shard_task)."""

    job: ObjectJob
    cad_path: Path  # absolute
    kind: str  # DEPTH.name or RGBD.name
    config: RenderConfig
    rgbd: RGBDConfig
    threads: int  # Blender's
    timeout_s: float
    worker_argv: tuple[str, ...] | None = None
    exr_codec: str = "NONE"


def run_shard_task(task: ShardTask, on_view: Callable[[], None] = lambda: None) -> int:
    """Load the mesh, plan its views and render the shard; returns the number of views."""
    mesh = load_mesh(task.cad_path)
    plan = (depth_plan(task.config, mesh) if task.kind == DEPTH.name
            else rgbd_view_plan(task.rgbd, mesh, task.job.mesh_sha256))
    return render_object(task.job, mesh, plan, threads=task.threads, timeout_s=task.timeout_s,
                         on_view=on_view, worker_argv=task.worker_argv,
                         exr_codec=task.exr_codec)
