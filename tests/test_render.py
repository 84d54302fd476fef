"""The render stage with real Blender, real EXR and real HDF5 on tiny grids."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from conftest import TINY_CONFIG
from test_meshes import write_bad_meshes

from rgb2cad.cache.render_index import read_render_index
from rgb2cad.cache.shards import RGBD, Shard, check_shard
from rgb2cad.cli import main as cli
from rgb2cad.geometry.camera import backproject_depth, invert_pose, pixel_rays, project
from rgb2cad.pipeline.meshes import file_sha256
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects
from rgb2cad.pipeline.render.config import RenderConfig

QUIET = RenderOptions(progress=False)


def load_cache_mesh(cache, entry):
    cad_dir = json.loads((cache / "index.json").read_text())["cad_dir"]
    return trimesh.load(os.path.join(cad_dir, entry.mesh_path), force="mesh", process=False)


def ray_cast_depth(mesh, K, cam_from_obj, height, width):
    """z-depth (H, W) of the first hits of rays through every pixel centre; 0 on a miss."""
    world_from_cam = invert_pose(cam_from_obj)
    dirs = pixel_rays(K, height, width).reshape(-1, 3) @ world_from_cam[:3, :3].T
    origins = np.repeat(world_from_cam[None, :3, 3], len(dirs), axis=0)
    hits, ray_ids, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    depth = np.zeros(height * width)
    depth[ray_ids] = (hits @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3])[:, 2]
    return depth.reshape(height, width)


def test_depth_equals_ray_cast_through_same_K_and_pose(tiny_cache):
    for entry in read_render_index(tiny_cache):
        mesh = load_cache_mesh(tiny_cache, entry)
        with Shard(entry.shard_path) as shard:
            K, poses = shard.K, shard.array("cam_from_obj")
            for view in (0, 5, 13, 22):
                depth = shard.depth(view)
                expected = ray_cast_depth(mesh, K, poses[view], *depth.shape)
                hit = expected > 0
                assert hit.sum() > 50, "the object should fill part of the frame"
                # Background pixels miss the mesh and vice versa (a few silhouette pixels may
                # differ by floating point).
                assert ((depth > 0) != hit).mean() < 0.005
                both = hit & (depth > 0)
                rel = np.abs(depth[both] - expected[both]) / expected[both]
                assert np.median(rel) < 1e-4 and np.percentile(rel, 90) < 1e-3


def test_backprojected_depth_lands_on_the_mesh_surface(tiny_cache):
    entry = read_render_index(tiny_cache)[0]
    mesh = load_cache_mesh(tiny_cache, entry)
    scale = float(np.linalg.norm(mesh.extents))
    with Shard(entry.shard_path) as shard:
        for view in (1, 9, 20):
            points, _ = backproject_depth(shard.depth(view), shard.K,
                                          shard.array("cam_from_obj")[view])
            _, dist, _ = trimesh.proximity.closest_point(mesh, points)
            assert np.median(dist) < 1e-5 * scale and np.percentile(dist, 99) < 1e-3 * scale


def test_shard_layout_is_the_documented_contract(tiny_cache):
    entries = read_render_index(tiny_cache)
    assert [e.object_id for e in entries] == ["chair", "mug"]
    mesh_path = json.loads((tiny_cache / "index.json").read_text())["cad_dir"] + "/mug.ply"
    with h5py.File(entries[1].shard_path, "r") as f:
        n = TINY_CONFIG.num_views()
        assert f["depth"].shape == (n, 64, 64) and f["depth"].dtype == np.float32
        assert f["K"].shape == (3, 3) and f["K"].dtype == np.float64
        np.testing.assert_allclose(f["K"][()], TINY_CONFIG.K())
        assert f["cam_from_obj"].shape == (n, 4, 4)
        for name in ("azimuth", "elevation", "distance"):
            assert f[name].shape == (n,)
        assert f.attrs["object_id"] == "mug" and f.attrs["mesh_path"] == "mug.ply"
        assert f.attrs["mesh_sha256"] == file_sha256(mesh_path)
        assert RenderConfig.from_json(f.attrs["render_config"]) == TINY_CONFIG
        assert f.attrs["blender_version"].startswith(("4.", "5."))
        assert int(f.attrs["format_version"]) == 1
        # cam_from_obj maps the file's own coordinates: the mesh's box centre is at the image
        # centre at the stored distance in every view.
        mesh = trimesh.load(mesh_path, force="mesh", process=False)
        centre = mesh.bounds.mean(axis=0)
        for pose, dist in zip(f["cam_from_obj"][()], f["distance"][()], strict=True):
            np.testing.assert_allclose(project(f["K"][()], pose, centre[None])[0], [31.5, 31.5],
                                       atol=1e-6)
            assert (pose[:3, :3] @ centre + pose[:3, 3])[2] == pytest.approx(dist)
        degrees = np.degrees(f["elevation"][()])
        assert sorted(set(np.round(degrees))) == [-45, 0, 45]


@pytest.fixture
def one_object_cache(tmp_path):
    cad_dir = write_builtin_objects(tmp_path / "cad", ["wrench", "hammer"])
    out = tmp_path / "cache"
    summary = render_cache(cad_dir, out, TINY_CONFIG, QUIET)
    assert sorted(summary.rendered) == ["hammer", "wrench"]
    return cad_dir, out


def test_rerun_skips_and_damaged_shard_is_rendered_again(one_object_cache):
    cad_dir, out = one_object_cache
    again = render_cache(cad_dir, out, TINY_CONFIG, QUIET)
    assert sorted(again.cached) == ["hammer", "wrench"] and again.rendered == []
    entries = {e.object_id: e.shard_path for e in read_render_index(out)}
    data = entries["wrench"].read_bytes()
    entries["wrench"].write_bytes(data[: len(data) // 2])  # truncated, e.g. by a full disk
    assert check_shard(entries["wrench"]) is not None
    repaired = render_cache(cad_dir, out, TINY_CONFIG, QUIET)
    assert repaired.rendered == ["wrench"] and repaired.cached == ["hammer"]
    assert check_shard(entries["wrench"]) is None
    forced = render_cache(cad_dir, out, TINY_CONFIG, RenderOptions(progress=False, force=True))
    assert sorted(forced.rendered) == ["hammer", "wrench"]


def test_changed_config_or_mesh_gets_a_new_shard(one_object_cache):
    cad_dir, out = one_object_cache
    before = {e.object_id: e.shard_path for e in read_render_index(out)}
    (cad_dir / "wrench.ply").write_bytes((cad_dir / "hammer.ply").read_bytes())
    summary = render_cache(cad_dir, out, TINY_CONFIG, QUIET)
    after = {e.object_id: e.shard_path for e in read_render_index(out)}
    # The wrench file now holds the hammer's bytes: same content, same shard.
    assert after["wrench"] == after["hammer"] == before["hammer"]
    assert summary.rendered == []
    other = RenderConfig(az_step_deg=180.0, el_step_deg=45.0, size=32, distance_factors=(1.2,))
    summary = render_cache(cad_dir, out, other, QUIET)
    # New settings: a new shard, rendered once for the two files with the same bytes.
    assert summary.rendered == ["hammer"] and summary.cached == ["wrench"]
    entries = {e.object_id: e.shard_path for e in read_render_index(out)}
    assert entries["hammer"] == entries["wrench"] != before["hammer"]


def test_bad_meshes_fail_alone_and_the_batch_goes_on(tmp_path):
    cad_dir = write_builtin_objects(tmp_path / "cad", ["screwdriver"])
    reasons = write_bad_meshes(cad_dir)
    result = CliRunner().invoke(cli, ["-q", "render", "--cad-dir", str(cad_dir), "--out",
                                      str(tmp_path / "cache"), "--az-step", "180", "--el-step",
                                      "90", "--size", "32", "--distances", "1.2"])
    assert result.exit_code == 1, result.output
    index = json.loads((tmp_path / "cache" / "index.json").read_text())
    assert list(index["objects"]) == ["screwdriver"]
    assert check_shard(tmp_path / "cache" / index["objects"]["screwdriver"]["shard"]) is None
    for name, words in reasons.items():
        oid = name.rsplit(".", 1)[0]
        assert name in index["failed"][oid] and words in index["failed"][oid]
    errors = [line for line in result.stderr.splitlines() if line.startswith("ERROR")]
    assert len(errors) == len(reasons)
    assert "rendered 1, cached 0, failed 6 objects" in result.stdout


CRASHING_WORKER = """
import json, os, signal, sys, time
from pathlib import Path
job = json.loads((Path(sys.argv[1]) / "job.json").read_text())
if job["object_id"] == "mug":
    os.kill(os.getpid(), signal.SIGSEGV)
if job["object_id"] == "hammer":
    time.sleep(120)
from rgb2cad.worker.blender import main
sys.exit(main(Path(sys.argv[1])))
"""


def test_blender_crash_or_timeout_fails_one_object(tmp_path):
    cad_dir = write_builtin_objects(tmp_path / "cad", ["mug", "hammer", "wrench"])
    wrapper = tmp_path / "worker.py"
    wrapper.write_text(CRASHING_WORKER)
    config = RenderConfig(az_step_deg=180.0, el_step_deg=90.0, size=32, distance_factors=(1.2,))
    options = RenderOptions(progress=False, timeout_s=8.0, workers=2)
    summary = render_cache(cad_dir, tmp_path / "cache", config, options,
                           worker_argv=[sys.executable, str(wrapper)])
    assert summary.rendered == ["wrench"]
    assert "crashed (signal SIGSEGV)" in summary.failed["mug"]
    assert "timed out" in summary.failed["hammer"]
    assert not (tmp_path / "cache" / "work").exists()


def test_kill_9_at_any_moment_then_resume(tmp_path):
    cad_dir = write_builtin_objects(tmp_path / "cad", ["chair", "table", "bed", "desk"])
    out = tmp_path / "cache"
    args = [sys.executable, "-m", "rgb2cad.cli", "-q", "render", "--cad-dir", str(cad_dir),
            "--out", str(out), "--az-step", "90", "--el-step", "45", "--size", "48"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and len(list((out / "shards").glob("*.h5"))) < 2:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    survivors = {p: p.stat().st_mtime_ns for p in (out / "shards").glob("*.h5")}
    assert survivors, "the run should have finished some shards before the kill"
    for path in survivors:
        assert check_shard(path) is None  # no finished-looking half shard
    result = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert f"cached {len(survivors)}," in result.stdout
    for path, mtime in survivors.items():
        assert path.stat().st_mtime_ns == mtime  # finished work was not redone
    entries = read_render_index(out)
    assert [e.object_id for e in entries] == ["bed", "chair", "desk", "table"]
    assert all(check_shard(e.shard_path) is None for e in entries)
    assert not list(out.rglob("*.tmp-*"))


def test_keep_exr_and_builtin_default(tmp_path):
    runner = CliRunner()
    out = tmp_path / "cache"
    result = runner.invoke(cli, ["-q", "render", "--out", str(out), "--az-step", "180",
                                 "--el-step", "90", "--size", "16", "--distances", "1.5",
                                 "--keep-exr"])
    assert result.exit_code == 0, result.output
    entries = read_render_index(out)
    assert len(entries) == 9 and "mug" in [e.object_id for e in entries]
    assert len(list((out / "exr" / "mug" / "depth").glob("*.exr"))) == 2
    shutil.rmtree(out / "exr")
    result = runner.invoke(cli, ["-q", "render", "--out", str(out), "--az-step", "180",
                                 "--el-step", "90", "--size", "16", "--distances", "1.5"])
    assert "rendered 0, cached 9" in result.stdout


def test_bad_options_are_usage_errors(tmp_path):
    result = CliRunner().invoke(cli, ["render", "--distances", "0.5,1", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "distance factors must be >= 1" in result.output
    result = CliRunner().invoke(cli, ["render", "--cad-dir", str(tmp_path / "nope")])
    assert result.exit_code == 1 and "CAD folder not found" in result.output


def test_a_second_render_into_a_cache_in_use_waits_for_the_first(tmp_path):
    """Another process holds the cache (a render in progress): render waits, saying who
    holds it, and touches nothing meanwhile (it would delete that render's temporary files);
    once the holder is gone (killed, so the OS dropped its lock), rendering goes ahead. Asked
    not to wait, it stops at once naming the holder."""
    from rgb2cad.cache.lock import CacheLockedError

    cache = tmp_path / "cache"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\n"
         "from rgb2cad.cache.lock import exclusive_lock\n"
         f"with exclusive_lock({str(cache)!r}, 'rgb2cad render'):\n"
         "    print('locked', flush=True); time.sleep(120)\n"],
        stdout=subprocess.PIPE, text=True)
    cad = write_builtin_objects(tmp_path / "cad", ["mug"])
    render = None
    try:
        assert holder.stdout.readline().strip() == "locked"
        (cache / "shards").mkdir(parents=True, exist_ok=True)
        (cache / "shards" / "x.h5.tmp-1").write_text("a render's file in progress")
        with pytest.raises(CacheLockedError, match=r"rgb2cad render \(pid \d+\) is writing"):
            render_cache(cad, cache, TINY_CONFIG, RenderOptions(progress=False, wait=False))
        render = subprocess.Popen(
            [sys.executable, "-m", "rgb2cad.cli", "render", "--cad-dir", str(cad), "--out",
             str(cache), "--az-step", "90", "--el-step", "45", "--size", "64"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        waiting = render.stderr.readline()
        assert "rgb2cad render (pid" in waiting and "waiting for it to finish" in waiting
        time.sleep(1.0)
        assert render.poll() is None and (cache / "shards" / "x.h5.tmp-1").exists()
        assert not list((cache / "shards").glob("*.h5"))
    finally:
        holder.kill()
        holder.wait()
    out, err = render.communicate(timeout=300)
    assert render.returncode == 0, err
    assert "rendered 1" in out and len(list((cache / "shards").glob("*.h5"))) == 1


def test_rgbd_views_are_aligned_with_the_object_depth(tmp_path):
    from rgb2cad.pipeline.render.appearance import RGBDConfig

    cad_dir = write_builtin_objects(tmp_path / "cad", ["chair"])
    rgbd = RGBDConfig(views=3, size=64, samples=4, clutter=3)
    config = RenderConfig(az_step_deg=180.0, el_step_deg=90.0, size=32, distance_factors=(1.2,))
    summary = render_cache(cad_dir, tmp_path / "cache", config, QUIET, rgbd=rgbd)
    assert summary.ok, summary.failed
    entry = read_render_index(tmp_path / "cache")[0]
    assert check_shard(entry.rgbd_path, RGBD) is None
    mesh = trimesh.load(cad_dir / "chair.ply", force="mesh", process=False)
    with Shard(entry.rgbd_path) as shard:
        assert shard.kind.name == "rgbd" and shard.num_views == 3
        assert RGBDConfig.from_json(shard.attrs()["rgbd_config"]) == rgbd
        poses = shard.array("cam_from_obj")
        for view in range(3):
            rgb, depth = shard.rgb(view), shard.depth(view)
            assert rgb.shape == (64, 64, 3) and rgb.dtype == np.uint8 and rgb.std() > 5
            expected = ray_cast_depth(mesh, shard.K, poses[view], 64, 64)
            on = depth > 0
            assert on.sum() > 100
            # Object pixels hold the object's depth; clutter may hide some, never add any.
            assert (expected[on] > 0).mean() > 0.97
            both = on & (expected > 0)
            assert np.median(np.abs(depth[both] - expected[both]) / expected[both]) < 1e-3
    again = render_cache(cad_dir, tmp_path / "cache", config, QUIET, rgbd=rgbd)
    assert again.cached == ["chair"]
