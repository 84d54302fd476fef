"""Scale-out: shares of a catalogue (`--shard I/N`) merge into what one job writes, with real
Blender renders and real exports of a tiny trained network."""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import TINY_CONFIG

from rgb2cad.cli import main as cli
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render.merge import merge_caches
from rgb2cad.pipeline.sharding import Share, object_cost, partition, select_share

pytestmark = pytest.mark.scale_out


def test_partition_is_stable_disjoint_complete_and_balanced():
    costs = {f"obj{i:03d}": object_cost(size) for i, size in
             enumerate([0, 50 * 2**20, 3, 10 * 2**20, 7, 0, 0, 2**20, 4, 0, 0])}
    shares = partition(costs, 3)
    assert shares == partition(dict(reversed(list(costs.items()))), 3)  # order-free
    flat = [o for s in shares for o in s]
    assert sorted(flat) == sorted(costs) and len(flat) == len(set(flat))
    loads = sorted(sum(costs[o] for o in s) for s in shares)
    # The 50 MB mesh (cost 6) alone fills one share; the rest split evenly around it.
    assert loads[-1] == pytest.approx(6.0) and loads[1] - loads[0] <= 1.0
    assert select_share(costs, Share(2, 3)) == set(shares[1])
    assert select_share(costs, None) == set(costs)
    assert partition({"a": 1.0}, 3) == [["a"], [], []]  # more shares than objects: some idle


def test_share_parse_names_the_form():
    assert Share.parse("2/4") == Share(2, 4) and Share(2, 4).tag == "2-of-4"
    for bad in ("3/2", "0/2", "2", "a/b", "1/2/3"):
        with pytest.raises(ValueError, match="--shard must be I/N"):
            Share.parse(bad)
    result = CliRunner().invoke(cli, ["render", "--shard", "5/4", "--out", "x"])
    assert result.exit_code == 2 and "1 <= I <= N" in result.output
    from rgb2cad.pipeline.render.merge import missing_shares

    assert missing_shares([Path("index.d/1-of-3.json"), Path("index.d/3-of-3.json")]) == ["2/3"]


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in folder.rglob("*.h5")}


def test_render_shares_merge_to_the_full_render_byte_for_byte(tiny_cache, tmp_path):
    """tiny_cache is one job over chair and mug; here two shares into two folders, merged,
    and the same two shares into one folder, whose index rebuilds itself."""
    cad_dir = tiny_cache.parent / "cad"  # the same CAD folder: index.json names it
    quiet = {"progress": False}
    a, b = tmp_path / "a", tmp_path / "b"
    render_cache(cad_dir, a, TINY_CONFIG, RenderOptions(shard=Share(1, 2), **quiet))
    first = json.loads((a / "index.json").read_text())["objects"]
    assert len(first) == 1  # only share 1's object so far
    render_cache(cad_dir, b, TINY_CONFIG, RenderOptions(shard=Share(2, 2), **quiet))
    assert set(json.loads((b / "index.json").read_text())["objects"]).isdisjoint(first)

    full_index = (tiny_cache / "index.json").read_text()
    merged = tmp_path / "merged"
    summary = merge_caches(merged, [a, b])
    assert summary.objects == 2 and summary.copied == 2 and not summary.failed
    assert (merged / "index.json").read_text() == full_index
    assert _files(merged) == _files(tiny_cache)



def test_the_slurm_array_script_renders_its_shares_into_one_cache(tiny_cache, tmp_path):
    """examples/slurm/render_export.sbatch as Slurm runs it, task by task (array 0-1):
    both shares into one folder; the last to finish writes the full index."""
    import subprocess

    script = Path(__file__).parents[1] / "examples" / "slurm" / "render_export.sbatch"
    cache = tmp_path / "cache"
    for task in (0, 1):
        env = {**os.environ, "SLURM_ARRAY_TASK_ID": str(task), "SLURM_ARRAY_TASK_COUNT": "2",
               "RENDER_ARGS": "--az-step 90 --el-step 45 --size 64 --distances 1.1,1.6"}
        done = subprocess.run(["bash", str(script), str(tiny_cache.parent / "cad"), str(cache)],
                              env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        assert sorted(p.name for p in (cache / "index.d").iterdir())[-1] == f"{task + 1}-of-2.json"
    full_index = (tiny_cache / "index.json").read_text()
    assert (cache / "index.json").read_text() == full_index
    assert _files(cache) == _files(tiny_cache)
    # The merge after the array (the CLI's one-argument form) changes nothing.
    result = CliRunner().invoke(cli, ["-q", "merge", str(cache)])
    assert result.exit_code == 0, result.output
    assert (cache / "index.json").read_text() == full_index


def test_merge_refuses_caches_of_other_settings(tiny_cache, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(tiny_cache, other)
    index = json.loads((other / "index.json").read_text())
    index["render_config"]["size"] = 32
    (other / "index.json").write_text(json.dumps(index))
    result = CliRunner().invoke(cli, ["-q", "merge", str(tmp_path / "m"), str(tiny_cache),
                                      str(other)])
    assert result.exit_code == 1 and "other settings" in result.output


def test_export_shares_merge_to_the_full_repository_byte_for_byte(train_cache, tiny_run, repo,
                                                                   tmp_path):
    """`repo` is one export of chair and mug; here each share exports on its own (into
    two files, merged, and into one file)."""
    from rgb2cad.pipeline.export import export_repository

    parts = []
    for i in (1, 2):
        path = tmp_path / f"share{i}.h5"
        summary = export_repository(train_cache, tiny_run, path, progress=False,
                                    shard=Share(i, 2))
        assert len(summary.exported) == 1 and not summary.failed
        parts.append(path)
        export_repository(train_cache, tiny_run, tmp_path / "one.h5", progress=False,
                          shard=Share(i, 2))
    result = CliRunner().invoke(cli, ["-q", "merge", str(tmp_path / "merged.h5"), *map(str, parts)])
    assert result.exit_code == 0, result.output
    assert "2 objects" in result.output
    assert (tmp_path / "merged.h5").read_bytes() == repo.read_bytes()
    assert (tmp_path / "one.h5").read_bytes() == repo.read_bytes()


def _torchrun(*args, timeout=300):
    import subprocess
    import sys

    command = [sys.executable, "-m", "torch.distributed.run", "--standalone",
               "--nproc_per_node", "2", *map(str, args)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=env)
    assert done.returncode == 0, done.stderr[-3000:]


def _weights(run):
    from rgb2cad.model.checkpoint import load_model

    return load_model(run).net.state_dict()


def test_torchrun_two_processes_train_as_one_with_the_global_batch(train_cache, tmp_path):
    """2 processes (gloo) with 2 images each against 1 process with 4: the same weights after
    every step on both ranks, the same as the single process's; stopped at step 2 and resumed
    under torchrun with the command line, the same model as 4 steps straight."""
    import numpy as np
    import torch
    from ddp_worker import main as worker_main

    ddp, single = tmp_path / "ddp", tmp_path / "single"
    _torchrun(Path(__file__).with_name("ddp_worker.py"), train_cache, ddp, 4, 2)
    rank0 = json.loads((ddp / "weights-0.json").read_text())
    rank1 = json.loads((ddp / "weights-1.json").read_text())
    assert [r[0] for r in rank0] == [0, 1] and rank0 == rank1  # identical on both ranks
    assert not list(ddp.glob("*.tmp-*"))

    worker_main(str(train_cache), str(single), 4, 4)
    alone = np.array(json.loads((single / "weights-0.json").read_text()))
    assert np.allclose(np.array(rank0)[:, 1:], alone[:2, 1:], rtol=1e-5, atol=1e-6)

    _torchrun("-m", "rgb2cad", "-q", "train", "--cache", train_cache, "--out", ddp,
              "--resume", "--mode", "joint", "--steps", 4, "--batch", 4, "--size", 64,
              "--workers", 0, "--device", "cpu", "--backbone", "tiny", "--descriptor-dim", 64)
    log = [json.loads(line) for line in (ddp / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [0, 1, 2, 3]  # one log, rank 0's, resumed in place
    alone_log = [json.loads(line) for line in (single / "log.jsonl").read_text().splitlines()]
    assert np.allclose([r["total_loss"] for r in log], [r["total_loss"] for r in alone_log],
                       rtol=1e-4)  # the logged loss is the global batch's
    resumed, straight = _weights(ddp), _weights(single)
    for name, value in straight.items():
        # Adam divides by the root of tiny second moments: float noise grows to ~1e-6.
        assert torch.allclose(resumed[name], value, rtol=1e-4, atol=1e-5), name


def test_torchrun_logs_a_loss_that_one_process_lacks_and_trains_one_image_a_process(
        train_cache, tmp_path):
    """The logged losses are reduced over fixed names: a loss present in one process only is
    that process's value, not a shorter vector that gloo aborts on; and `--batch 2` over 2
    processes (one image each, a cross view in one of them) trains through every phase."""
    _torchrun(Path(__file__).with_name("ddp_worker.py"), "mean", tmp_path / "mean")
    for rank in (0, 1):
        reduced = json.loads((tmp_path / "mean" / f"mean-{rank}.json").read_text())
        assert reduced == {"total_loss": 2.0, "cross_view_loss": 0.5}

    # A catalogue where one object has no colour views: its images have no cross view, so
    # in the transfer and joint steps one process has cross_view_loss and the other not (the
    # reduction of unequal vectors that hung or aborted gloo before).
    from rgb2cad.model.data import QuadrupletDataset, rgbd_source
    from rgb2cad.pipeline.merge import merge_outputs
    from rgb2cad.pipeline.render import RenderConfig
    from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects

    bare = tmp_path / "bare"
    grid = RenderConfig(az_step_deg=30.0, el_step_deg=30.0, size=64, distance_factors=(1.2,))
    assert render_cache(write_builtin_objects(bare / "cad", ["table"]), bare / "cache", grid,
                        RenderOptions(progress=False)).ok
    mixed = tmp_path / "mixed"
    merge_outputs(mixed, [train_cache, bare / "cache"])
    data = QuadrupletDataset(mixed, 64, 8, 0, rgbd_source("synthetic", mixed), cross_view=True)
    crosses = [bool(data[i]["cross"]) for i in range(8)]
    assert crosses[4] != crosses[5] and crosses[6] != crosses[7]  # steps 2 and 3, one a rank

    run = tmp_path / "one-image"
    _torchrun("-m", "rgb2cad", "-q", "train", "--cache", mixed, "--out", run, "--steps", 4,
              "--batch", 2, "--size", 64, "--workers", 0, "--device", "cpu", "--backbone",
              "tiny", "--descriptor-dim", 64, timeout=120)
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["phase"] for r in log] == ["depth"] * 2 + ["transfer", "joint"]
    assert all(math.isfinite(r["total_loss"]) and "cross_view_loss" in r for r in log[2:])


def test_a_two_task_ray_render_writes_the_shards_of_a_plain_render(tiny_cache, tmp_path):
    """`--ray auto` on this machine: a local Ray runtime of 2 tasks, one per object."""
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install '.[ray]')")
    out = tmp_path / "ray"
    result = CliRunner().invoke(cli, [
        "-q", "render", "--cad-dir", str(tiny_cache.parent / "cad"), "--out", str(out),
        "--az-step", "90", "--el-step", "45", "--size", "64", "--distances", "1.1,1.6",
        "--ray", "auto", "--workers", "2"])
    assert result.exit_code == 0, result.output
    assert "rendered 2, cached 0, failed 0 objects; 48 views" in result.output
    assert (out / "index.json").read_text() == (tiny_cache / "index.json").read_text()
    assert _files(out) == _files(tiny_cache)


def _low_rank_catalogue(n, per_object=60, dim=64, rank=12, seed=0):
    """n objects of unit descriptors near one shared subspace (as a network's are)."""
    import numpy as np

    basis = np.random.default_rng(seed).standard_normal((rank, dim))
    catalogue = {}
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        desc = rng.standard_normal((per_object, rank)) @ basis
        desc += 0.05 * rng.standard_normal(desc.shape)
        catalogue[f"obj{i:03d}"] = (desc / np.linalg.norm(desc, axis=1, keepdims=True)
                                    ).astype(np.float32)
    return catalogue


@pytest.mark.parametrize("backend", ["faiss", "numpy"])
def test_the_catalogue_index_shortlists_the_object_a_photo_shows(backend, monkeypatch):
    import numpy as np

    from rgb2cad.pipeline.estimate import shortlist
    from rgb2cad.pipeline.estimate.config import CatalogueConfig

    if backend == "faiss":
        pytest.importorskip("faiss", reason="the faiss extra is not installed")
    else:
        monkeypatch.setattr(shortlist, "_faiss", lambda: None)
    catalogue = _low_rank_catalogue(150)
    config = CatalogueConfig(dims=12, shortlist=5, nprobe=4)
    index = shortlist.CatalogueIndex.build(lambda: iter(catalogue.items()), config)
    assert index.backend == backend and len(index.owners) == 150 * 60
    rng = np.random.default_rng(1)
    for oid in ("obj000", "obj077", "obj149"):
        desc = catalogue[oid][rng.choice(60, 30, replace=False)]
        desc = desc + 0.3 / 8 * rng.standard_normal(desc.shape).astype(np.float32)
        found = index.shortlist(desc / np.linalg.norm(desc, axis=1, keepdims=True), config)
        assert len(found) == 5 and found[0] == oid


def test_the_index_is_cached_beside_the_repository_and_rebuilt_when_stale(
        train_cache, tiny_run, repo, tmp_path):
    """Estimator.load of a catalogue at CatalogueConfig.index_from objects builds the index
    once (REPO.h5.index/), reads it afterwards and rebuilds it after the repository changed;
    the shortlist of every object gives the pose that exact matching gives."""
    import numpy as np

    from rgb2cad.cache.render_index import read_render_index
    from rgb2cad.cache.shards import Shard
    from rgb2cad.pipeline.estimate import EstimateConfig, Estimator
    from rgb2cad.pipeline.estimate.shortlist import index_dir, load_index

    path = tmp_path / "repo.h5"
    shutil.copyfile(repo, path)
    config = EstimateConfig().replace(catalogue__index_from=2, search__candidates=0,
                                      edges__candidates=0, templates__candidates=0)
    assert load_index(path, config.catalogue) is None
    with_index = Estimator.load(tiny_run, path, config)
    assert with_index.index is not None and (index_dir(path) / "meta.json").is_file()
    assert load_index(path, config.catalogue).object_ids == with_index.index.object_ids
    os.utime(path, ns=(1, 1))  # another repository at that path
    assert load_index(path, config.catalogue) is None
    Estimator.load(tiny_run, path, config)
    assert load_index(path, config.catalogue) is not None

    exact = Estimator.load(tiny_run, path, config.replace(catalogue__index_from=0))
    assert exact.index is None
    entry = read_render_index(train_cache)[0]
    with Shard(entry.shard_path) as shard:
        depth, K = shard.depth(5), shard.K
    a, b = with_index.estimate(depth, K), exact.estimate(depth, K)
    assert a.object_id == b.object_id and np.allclose(a.cam_from_obj, b.cam_from_obj)


def test_a_two_task_ray_export_writes_the_repository_of_a_plain_export(train_cache, tiny_run,
                                                                       repo, tmp_path):
    """`export --ray auto --workers 2`: one task per share, into one repository."""
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install '.[ray]')")
    out = tmp_path / "ray.h5"
    result = CliRunner().invoke(cli, ["-q", "export", "--cache", str(train_cache), "--model",
                                      str(tiny_run), "--out", str(out), "--ray", "auto",
                                      "--workers", "2"])
    assert result.exit_code == 0, result.output
    assert "exported 2, already there 0, failed 0 objects" in result.output
    assert out.read_bytes() == repo.read_bytes()


def test_evaluation_on_two_ray_actors_matches_one_process(train_cache, tiny_run, repo,
                                                          tmp_path):
    """`evaluate --ray auto --workers 2`: two Ray actors, each with the model, share the
    images and give the poses of one process, in the data set's order."""
    pytest.importorskip("ray", reason="the ray extra is not installed (pip install '.[ray]')")
    import numpy as np

    from rgb2cad.cache.repository import read_repository
    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.pipeline.datasets import load_views, write_views_dataset
    from rgb2cad.pipeline.evaluate import run_evaluation

    views = load_views(write_views_dataset(train_cache, tmp_path / "views"))[:8]
    repos, model = read_repository(repo), load_model(tiny_run)
    one = run_evaluation(views, repos, model, ("template",), progress=False)
    two = run_evaluation(views, repos, model, ("template",), progress=False, workers=2,
                         ray="auto")
    assert len(two["template"]) == len(one["template"]) == len(views)
    for a, b in zip(one["template"], two["template"], strict=True):
        assert a.instance.image == b.instance.image
        np.testing.assert_allclose(a.cam_from_obj, b.cam_from_obj)
