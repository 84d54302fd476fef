"""Faults, each with real processes and files: kill -9 and a rerun, a failing write (a real
file-size limit), two writers at once, foreign and damaged files. docs/failures.md lists
what each stage does."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from rgb2cad.cache.render_index import read_render_index
from rgb2cad.cache.repository import list_objects, parts_dir, read_repository
from rgb2cad.cache.shards import DEPTH, Shard, check_shard
from rgb2cad.pipeline.datasets import load_views, write_views_dataset
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects
from rgb2cad.pipeline.render.config import RenderConfig

pytestmark = pytest.mark.slow
GRID = ["--az-step", "90", "--el-step", "45", "--size", "64", "--distances", "1.1,1.6"]
GRID_CONFIG = RenderConfig(az_step_deg=90.0, el_step_deg=45.0, size=64,
                           distance_factors=(1.1, 1.6))


def _rgb2cad(*args, **popen) -> subprocess.Popen:
    """`rgb2cad ARGS` in a process of its own (what a user runs, and what kill -9 hits)."""
    return subprocess.Popen([sys.executable, "-m", "rgb2cad.cli", "-q", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def _finish(proc: subprocess.Popen, timeout: float = 300) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def _kill_when(proc: subprocess.Popen, ready, timeout: float = 120) -> bool:
    """kill -9 the process once ready() holds (polled every 10 ms); False where it ended
    first."""
    end = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < end:
        if ready():
            proc.send_signal(signal.SIGKILL)
            proc.communicate()
            return True
        time.sleep(0.01)
    proc.communicate()
    return False


def _file_size_limit(limit: int):
    """A real failing write for a child process: files it writes stop at `limit` bytes
    (EFBIG, as a full disk gives ENOSPC), inherited by its own children."""
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def _depths(cache: Path) -> dict[str, np.ndarray]:
    found = {}
    for entry in read_render_index(cache):
        assert check_shard(entry.shard_path, DEPTH) is None
        with Shard(entry.shard_path) as shard:
            found[entry.object_id] = np.stack([shard.depth(i) for i in range(shard.num_views)])
    return found


def _shard_times(cache: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in (cache / "shards").glob("*.h5")}


def test_render_killed_at_random_moments_resumes_without_loss_or_redoing(tmp_path):
    cad = write_builtin_objects(tmp_path / "cad", ["chair", "mug"])
    reference = render_cache(cad, tmp_path / "reference", GRID_CONFIG,
                             RenderOptions(progress=False))
    assert reference.ok
    cache = tmp_path / "cache"
    rng = np.random.default_rng(7)
    for delay in rng.uniform(0.5, 6.0, size=2):
        deadline = time.monotonic() + delay
        _kill_when(_rgb2cad("render", "--cad-dir", cad, "--out", cache, "--workers", 1, *GRID),
                   lambda d=deadline: time.monotonic() > d)
    before = _shard_times(cache)
    code, _, err = _finish(_rgb2cad("render", "--cad-dir", cad, "--out", cache, *GRID))
    assert code == 0, err
    after = _shard_times(cache)
    assert {k: after[k] for k in before} == before  # finished shards were not redone
    assert not list((cache / "shards").glob("*.tmp-*"))
    expected = _depths(tmp_path / "reference")
    found = _depths(cache)
    assert sorted(found) == sorted(expected) == ["chair", "mug"]
    for oid in expected:
        np.testing.assert_array_equal(found[oid], expected[oid])


def test_two_renders_into_one_cache_at_once_both_finish(tmp_path):
    cad = write_builtin_objects(tmp_path / "cad", ["chair", "mug"])
    cache = tmp_path / "cache"
    first = _rgb2cad("render", "--cad-dir", cad, "--out", cache, *GRID)
    time.sleep(0.5)
    second = subprocess.Popen([sys.executable, "-m", "rgb2cad.cli", "render", "--cad-dir",
                               str(cad), "--out", str(cache), *GRID], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    (code1, _, err1), (code2, out2, err2) = _finish(first), _finish(second)
    assert code1 == 0 and code2 == 0, err1 + err2
    assert "waiting for it to finish" in err2
    assert "cached 2" in out2  # the second found the first's shards complete
    assert sorted(_depths(cache)) == ["chair", "mug"]


def test_a_failing_write_during_render_leaves_no_shard_and_says_why(tmp_path):
    cad = write_builtin_objects(tmp_path / "cad", ["mug"])
    grid = ["--az-step", "15", "--el-step", "45", "--size", "64", "--distances", "1.1,1.6"]
    code, _, err = _finish(_rgb2cad("render", "--cad-dir", cad, "--out", tmp_path / "full",
                                    *grid))
    assert code == 0, err
    size = next((tmp_path / "full" / "shards").glob("*.h5")).stat().st_size
    # Blender's EXRs of 64 px views (86 kB) fit under the limit; the 144-view shard does not.
    assert size > 2 * 100_000
    cache = tmp_path / "cache"
    code, _, err = _finish(_rgb2cad("render", "--cad-dir", cad, "--out", cache, *grid,
                                    preexec_fn=_file_size_limit(size // 2)))
    assert code == 1
    assert "cannot write (File too large); free disk space and run `rgb2cad render` again" \
        in err
    assert not list((cache / "shards").glob("*"))  # no shard, whole or partial
    assert read_render_index(cache) == []


def _repository_arrays(path: Path) -> dict:
    return {oid: (r.descriptors, r.xyz, r.outline_faces)
            for oid, r in read_repository(path).items()}


def test_export_killed_then_rerun_loses_nothing_and_redoes_nothing(train_cache, tiny_run, repo,
                                                                   tmp_path):
    out = tmp_path / "repo.h5"
    args = ("export", "--cache", train_cache, "--model", tiny_run, "--out", out)
    killed = _kill_when(_rgb2cad(*args), lambda: any(parts_dir(out).glob("*.h5")))
    assert killed and list_objects(out)  # after the first object, before the merge
    for delay in np.random.default_rng(3).uniform(0.5, 4.0, size=1):  # and at any moment
        deadline = time.monotonic() + delay
        _kill_when(_rgb2cad(*args), lambda d=deadline: time.monotonic() > d)
    finished = list_objects(out)  # in the repository or waiting as parts
    code, stdout, err = _finish(_rgb2cad(*args))
    assert code == 0, err
    assert f"exported {2 - len(finished)}, already there {len(finished)}" in stdout
    expected, found = _repository_arrays(repo), _repository_arrays(out)
    assert sorted(found) == sorted(expected) == ["chair", "mug"]
    for oid in expected:
        for a, b in zip(found[oid], expected[oid], strict=True):
            np.testing.assert_array_equal(a, b)
    assert not list(parts_dir(out).glob("*"))


def test_two_exports_into_one_repository_at_once_both_finish(train_cache, tiny_run, tmp_path):
    out = tmp_path / "repo.h5"
    args = ("export", "--cache", train_cache, "--model", tiny_run, "--out", out)
    first, second = _rgb2cad(*args), _rgb2cad(*args)
    (code1, _, err1), (code2, _, err2) = _finish(first), _finish(second)
    assert code1 == 0 and code2 == 0, err1 + err2
    assert sorted(read_repository(out)) == ["chair", "mug"]
    assert not list(parts_dir(out).glob("*"))


def test_a_failing_write_during_export_leaves_no_group_and_says_why(train_cache, tiny_run,
                                                                    tmp_path):
    out = tmp_path / "repo.h5"
    code, stdout, err = _finish(_rgb2cad("export", "--cache", train_cache, "--model", tiny_run,
                                         "--out", out, preexec_fn=_file_size_limit(20_000)))
    assert code == 1
    assert "cannot write (File too large); free disk space and run `rgb2cad export` again" \
        in err
    assert "exported 0, already there 0, failed 2" in stdout
    assert not out.exists() and not list(parts_dir(out).glob("*"))
    assert list_objects(out) == []


def _photos(train_cache: Path, folder: Path, count: int) -> list[Path]:
    views = load_views(write_views_dataset(train_cache, folder / "views"))
    photos = []
    for k in range(count):
        photos.append(folder / f"photo_{k:02d}.png")
        shutil.copy(views[k % len(views)].image, photos[-1])
    return photos


def test_batch_estimate_killed_then_rerun_skips_the_finished_images(train_cache, tiny_run, repo,
                                                                    tmp_path):
    photos = _photos(train_cache, tmp_path, 6)
    out = tmp_path / "results.json"
    # Without edge templates and the edge search: quicker, and the batch's bookkeeping is
    # what is tested.
    args = ("estimate", *photos, "--repo", repo, "--model", tiny_run, "--K", "80,80,31.5,31.5",
            "--size", "128", "--template-candidates", 0, "--edge-candidates", 0, "--out", out)
    journal = out.with_name(out.name + ".partial.jsonl")

    def two_done() -> bool:
        return journal.is_file() and journal.read_text().count("\n") >= 2

    assert _kill_when(_rgb2cad(*args), two_done)
    deadline = time.monotonic() + np.random.default_rng(5).uniform(1.0, 6.0)
    _kill_when(_rgb2cad(*args), lambda: time.monotonic() > deadline)  # at any moment
    done = [json.loads(line)["image"] for line in journal.read_text().splitlines()
            if line.endswith("}")] if journal.is_file() else []
    if out.is_file():
        done += [r["image"] for r in json.loads(out.read_text())]
    # The rest in two processes: results as they finish, the file in the photos' order.
    code, stdout, err = _finish(_rgb2cad(*args, "--workers", 2))
    assert code == 0, err
    again = [json.loads(line)["image"] for line in stdout.splitlines()]
    assert sorted(again) == sorted(set(map(str, photos)) - set(done))  # nothing redone
    records = json.loads(out.read_text())
    assert [r["image"] for r in records] == [str(p) for p in photos]
    assert all(r.get("object_id") for r in records) and not journal.exists()
    if again:  # a worker's pose is this process's
        code, stdout, _ = _finish(_rgb2cad("estimate", again[0], *args[1 + len(photos):-2]))
        one = json.loads(stdout.splitlines()[-1])
        two = next(r for r in records if r["image"] == again[0])
        np.testing.assert_allclose(one["R"], two["R"], atol=1e-9)
    code, stdout, _ = _finish(_rgb2cad(*args))  # all done: nothing to do
    assert code == 0 and stdout == "" and json.loads(out.read_text()) == records


TRAIN_SCRIPT = """
import sys
from rgb2cad.model.network import NetworkConfig
from rgb2cad.model.train import TrainConfig, train
config = TrainConfig(steps=10, batch=2, size=64, workers=0, checkpoint_every=3,
                     network=NetworkConfig(backbone="tiny", descriptor_dim=64, kpn_channels=32))
train(sys.argv[1], sys.argv[2], config, resume=len(sys.argv) > 3, progress=False)
"""


def test_training_killed_then_resumed_ends_with_the_weights_of_an_uninterrupted_run(
        train_cache, tmp_path):
    def run(run_dir: Path, *resume: str) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-c", TRAIN_SCRIPT, str(train_cache),
                                 str(run_dir), *resume], stderr=subprocess.PIPE, text=True)

    assert run(tmp_path / "whole").wait() == 0
    log = tmp_path / "cut" / "log.jsonl"
    # Killed between checkpoints (at steps 3 and 6): the resumed run redoes a step or two.
    assert _kill_when(run(tmp_path / "cut"),
                      lambda: log.is_file() and log.read_text().count("\n") >= 5)
    assert run(tmp_path / "cut", "--resume").wait() == 0
    whole = torch.load(tmp_path / "whole" / "model.pt", weights_only=True)["state_dict"]
    cut = torch.load(tmp_path / "cut" / "model.pt", weights_only=True)["state_dict"]
    assert whole.keys() == cut.keys()
    for name in whole:
        torch.testing.assert_close(cut[name], whole[name], rtol=0, atol=1e-6, msg=name)
    assert len(log.read_text().splitlines()) == 10


def _one_line_error(result, *says: str) -> None:
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    for text in says:
        assert text in lines[0], lines[0]


def test_foreign_and_damaged_files_get_one_line_naming_the_file(train_cache, tiny_run, repo,
                                                                tmp_path):
    from click.testing import CliRunner

    from rgb2cad.cli import main as cli

    runner = CliRunner()
    photo = _photos(train_cache, tmp_path, 1)[0]
    estimate = ["-q", "estimate", str(photo), "--K", "80,80,31.5,31.5"]
    # Another tool's HDF5 file where a shard belongs: train and export name it.
    cache = tmp_path / "cache"
    shutil.copytree(train_cache, cache)
    shard = read_render_index(cache)[0].shard_path
    shard.unlink()
    with h5py.File(shard, "w") as f:
        f["table"] = np.arange(10)
    result = runner.invoke(cli, ["-q", "train", "--cache", str(cache), "--out",
                                 str(tmp_path / "run"), "--backbone", "tiny", "--steps", "1"])
    _one_line_error(result, str(shard), "incomplete", "run `rgb2cad render` again")
    with pytest.raises(ValueError, match="not an rgb2cad shard"):
        Shard(shard)
    # A repository of another format version.
    old = tmp_path / "old.h5"
    shutil.copy(repo, old)
    with h5py.File(old, "a") as f:
        f.attrs["format"] = "rgb2cad-repository/0"
    result = runner.invoke(cli, [*estimate, "--repo", str(old), "--model", str(tiny_run)])
    _one_line_error(result, str(old), "format rgb2cad-repository/0", "export it again")
    # A repository that is not HDF5 at all.
    (tmp_path / "junk.h5").write_bytes(b"\0" * 100)
    result = runner.invoke(cli, [*estimate, "--repo", str(tmp_path / "junk.h5"), "--model",
                                 str(tiny_run)])
    _one_line_error(result, "junk.h5: cannot open repository", "export it again")
    # A model of another format version.
    blob = torch.load(tiny_run / "model.pt", weights_only=True)
    blob["format"] = "rgb2cad-model/0"
    (tmp_path / "old_run").mkdir()
    torch.save(blob, tmp_path / "old_run" / "model.pt")
    result = runner.invoke(cli, [*estimate, "--repo", str(repo), "--model",
                                 str(tmp_path / "old_run")])
    _one_line_error(result, "format rgb2cad-model/0", "train it again")
    # A checkpoint of another backbone, resumed.
    run = tmp_path / "resumed"
    shutil.copytree(tiny_run, run)
    result = runner.invoke(cli, ["-q", "train", "--cache", str(train_cache), "--out", str(run),
                                 "--resume", "--backbone", "efficientnet-lite0"])
    _one_line_error(result, "checkpoint.pt: a checkpoint of another network",
                    "--backbone tiny", "resume with its options or give another --out")


@pytest.mark.parametrize(("options", "says"), [
    (["--K", "80,80,31.5"], "--K '80,80,31.5': expected fx,fy,cx,cy"),
    (["--K", "80,-80,31.5,31.5"], "focal lengths must be positive"),
    (["--bbox", "10,10,5,40"], "needs x0 < x1 and y0 < y1"),
    (["--bbox", "10,10,10,40"], "needs x0 < x1 and y0 < y1"),  # zero area
    (["--bbox", "500,500,600,600"], "lies outside the 64x64 image"),
    (["--bbox", "1,2,3"], "expected four numbers"),
    (["--camera", "CAMERA"], "no intrinsics; write"),
    (["--focal-mm", "35"], "--focal-mm and --sensor-mm go together"),
    (["--object", "sofa"], "unknown object id 'sofa'"),
])
def test_malformed_options_are_refused_before_any_work(train_cache, repo, tmp_path, options,
                                                       says):
    from click.testing import CliRunner

    from rgb2cad.cli import main as cli

    photo = _photos(train_cache, tmp_path, 1)[0]
    (tmp_path / "camera.json").write_text(json.dumps({"width": 64}))
    options = [str(tmp_path / "camera.json") if o == "CAMERA" else o for o in options]
    # No model at --model: an option refused before any work never gets to load one.
    result = CliRunner().invoke(cli, ["-q", "estimate", str(photo), "--repo", str(repo),
                                      "--model", str(tmp_path / "no-model"), *options])
    _one_line_error(result, says)


def test_an_object_not_there_is_not_found_and_says_so(train_cache, tiny_run, repo):
    from rgb2cad.images import read_image
    from rgb2cad.pipeline.estimate import EstimateConfig, Estimator
    from rgb2cad.pipeline.estimate.config import MIN_SCORE

    inst = load_views(write_views_dataset(train_cache, train_cache.parent / "nf_views"))[0]
    rgb = read_image(inst.image)
    config = EstimateConfig().replace(templates__candidates=0, verify__min_score=1.0)
    estimator = Estimator.load(tiny_run, repo, config)
    # Above any evidence: the pose is refused, and still reported as the best guess.
    missing = estimator.estimate(rgb, inst.K, inst.bbox)
    assert not missing.ok and missing.evidence is not None and missing.inliers > 0
    assert missing.reason == (f"object not found: evidence {missing.evidence:.3f} is below "
                              "the 1 of --min-score")
    assert missing.to_json()["reason"] == missing.reason
    # Pure noise: its edges are everywhere and its colours split any silhouette, so the fit
    # rewards it; the evidence against the photo's own chance level does not, whatever the
    # model, so the default threshold refuses it.
    estimator.config = EstimateConfig().replace(templates__candidates=0)
    noise = np.random.default_rng(0).integers(0, 256, rgb.shape, dtype=np.uint8)
    guess = estimator.estimate(noise, inst.K, inst.bbox)
    assert guess.fit > MIN_SCORE > guess.evidence
    assert not guess.ok and guess.reason.startswith("object not found: evidence")


def test_evidence_is_high_at_the_true_pose_and_nil_off_it(train_cache, tiny_run, repo):
    from rgb2cad.cache.repository import read_repository
    from rgb2cad.images import read_image
    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.pipeline.estimate import EstimateConfig
    from rgb2cad.pipeline.estimate.estimator import object_presence
    from rgb2cad.pipeline.estimate.features import photo_features
    from rgb2cad.pipeline.estimate.outline import OutlineCache

    views = load_views(write_views_dataset(train_cache, train_cache.parent / "ev_views"))
    config, model, outlines = EstimateConfig(), load_model(tiny_run), OutlineCache()
    repos = read_repository(repo)
    for inst in views[:2]:
        features = photo_features(model, read_image(inst.image), inst.K, inst.bbox, config)
        repo_ = repos[inst.object_id]
        truth = object_presence(features, repo_, inst.cam_from_obj, config, outlines)
        shifted = inst.cam_from_obj.copy()
        shifted[:3, 3] += shifted[2, 3] * np.array([0.25, 0.0, 0.0])  # a box's width aside
        assert truth > 0.2, inst.object_id
        assert object_presence(features, repo_, shifted, config, outlines) < truth / 2


def test_a_24_mpx_photo_is_estimated_in_bounded_memory(train_cache, tiny_run, repo, tmp_path):
    import cv2

    view = cv2.imread(str(_photos(train_cache, tmp_path, 1)[0]))
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), cv2.resize(view, (6000, 4000), interpolation=cv2.INTER_LINEAR))
    proc = _rgb2cad("estimate", big, "--repo", repo, "--model", tiny_run, "--K",
                    "7500,7500,2999.5,1999.5", "--size", "128")
    _, status, usage = os.wait4(proc.pid, 0)
    out = proc.stdout.read()
    assert os.waitstatus_to_exitcode(status) == 0, proc.stderr.read()
    assert usage.ru_maxrss * 1024 < 2e9  # Linux reports kB
    assert json.loads(out)["object_id"] in ("chair", "mug")


CHILD = ("from rgb2cad.processes import die_with_parent\n"
         "die_with_parent()\n"
         "print('ready', flush=True)\n"
         "import time; time.sleep(120)\n")
PARENT = ("import subprocess, sys, time\n"
          f"child = subprocess.Popen([sys.executable, '-c', {CHILD!r}])\n"
          "print(child.pid, flush=True)\n"
          "time.sleep(120)\n")


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has ended, and waits for init to reap it


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_helper_processes_end_when_their_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    assert parent.stdout.readline().strip() == "ready"  # the child asked to die with it
    assert _running(child)
    parent.kill()
    parent.wait()
    end = time.monotonic() + 10
    while _running(child) and time.monotonic() < end:
        time.sleep(0.05)
    assert not _running(child)
