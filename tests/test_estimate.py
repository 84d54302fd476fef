"""Export, estimate and evaluate end to end with a tiny trained model on rendered objects."""

import json
import shutil

import cv2
import h5py
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from conftest import TINY

from rgb2cad.cache.repository import list_objects, read_repository
from rgb2cad.cli import main as cli
from rgb2cad.model.train import TrainConfig, train
from rgb2cad.pipeline.datasets import load_views, write_views_dataset
from rgb2cad.pipeline.export import ExportError, export_repository


def test_repository_layout_and_points_on_the_mesh(repo, train_cache):
    cad_dir = json.loads((train_cache / "index.json").read_text())["cad_dir"]
    repos = read_repository(repo)
    for oid, r in repos.items():
        m = len(r.descriptors)
        assert 0 < m <= 20 * 100 and r.descriptors.shape[1] == 64
        assert r.xyz.shape == (m, 3) and r.view.shape == (m,) and r.view.max() < 20
        assert r.view_cam_from_obj.shape == (20, 4, 4) and r.view_global.shape[0] == 20
        np.testing.assert_allclose(np.linalg.norm(r.descriptors, axis=1), 1.0, atol=2e-3)
        mesh = trimesh.load(f"{cad_dir}/{oid}.ply", force="mesh", process=False)
        _, dist, _ = trimesh.proximity.closest_point(mesh, r.xyz)
        assert np.median(dist) < 1e-3 * np.linalg.norm(mesh.extents)
        assert len(r.outline_faces) > 0
    with h5py.File(repo, "r") as f:
        assert {"model_sha256", "train_config", "export_config"} <= set(f.attrs)


def test_an_outline_of_unshared_vertices_is_told_to_be_re_exported(repo, caplog):
    """A repository whose outline repeats each face's corners (as export wrote Pix3D's OBJ
    files before it welded them) has edges of one face everywhere, read as contours: the
    estimate warns, naming the object and the fix; the exported, welded outline does not."""
    import logging

    from rgb2cad.cache import repository
    from rgb2cad.pipeline.estimate import EstimateConfig
    from rgb2cad.pipeline.estimate.outline import OutlineCache, open_edge_share

    config = EstimateConfig()
    stored = read_repository(repo)["chair"]
    faces = stored.outline_faces
    soup = repository.ObjectRepository(**{
        **stored.__dict__, "derived": {},
        "outline_vertices": stored.outline_vertices[faces].reshape(-1, 3),
        "outline_faces": np.arange(3 * len(faces)).reshape(-1, 3)})
    with caplog.at_level(logging.WARNING, logger="rgb2cad.pipeline.estimate.outline"):
        welded = OutlineCache().edges(stored, config.edges.faces, config.verify.fit_faces)
        assert not caplog.records and open_edge_share(welded) < 0.1
        unwelded = OutlineCache().edges(soup, config.edges.faces, config.verify.fit_faces)
    assert open_edge_share(unwelded) == 1.0
    assert len(caplog.records) == 1
    assert "chair" in caplog.text and "re-export" in caplog.text


def test_export_stores_what_estimation_derives_and_a_reader_uses_it(repo, tmp_path):
    from rgb2cad.cache import repository
    from rgb2cad.pipeline.estimate import EstimateConfig
    from rgb2cad.pipeline.estimate.outline import OutlineCache, derive

    config = EstimateConfig()
    stored = read_repository(repo)["chair"]
    assert {n.split("-")[0] for n in stored.derived} == {"coarse", "edges", "templates"}
    bare = repository.ObjectRepository(**{**stored.__dict__, "derived": {}})
    # What the reader decodes is what it would compute, array for array.
    assert set(derive(bare, config)) == set(stored.derived)
    for name, arrays in derive(bare, config).items():
        for key, value in arrays.items():
            np.testing.assert_array_equal(stored.derived[name][key], value, err_msg=name)
    edges, fit, views = config.edges.faces, config.verify.fit_faces, config.templates.views
    kept, computed = OutlineCache(), OutlineCache()
    a = kept.templates(stored, edges, fit, views, config.templates.points)
    b = computed.templates(bare, edges, fit, views, config.templates.points)
    np.testing.assert_array_equal(a.points, b.points)
    # The roll boxes' bounding points come stored, for the default roll count.
    rolls = config.templates.rolls
    assert rolls in a._extremes and not b._extremes
    np.testing.assert_array_equal(a.extremes(rolls), b.extremes(rolls))
    # Stored indices beyond the templates' points (a damaged file) are computed instead.
    name = next(n for n in stored.derived if n.startswith("templates"))
    broken = {**stored.derived[name]}
    broken[f"extremes-{rolls}"] = broken[f"extremes-{rolls}"] + 1000
    damaged = repository.ObjectRepository(
        **{**stored.__dict__, "derived": {**stored.derived, name: broken}})
    c = OutlineCache().templates(damaged, edges, fit, views, config.templates.points)
    assert not c._extremes
    np.testing.assert_array_equal(c.extremes(rolls), b.extremes(rolls))
    np.testing.assert_array_equal(kept.edges(stored, edges, fit).triangles,
                                  computed.edges(bare, edges, fit).triangles)
    # Another version of the derived group is not read: estimation computes instead.
    copy = tmp_path / "repo.h5"
    shutil.copy(repo, copy)
    with h5py.File(copy, "a") as f:
        f["chair/derived"].attrs["format"] = "rgb2cad-derived/0"
    assert read_repository(copy)["chair"].derived == {}
    assert read_repository(copy)["mug"].derived


def test_export_resumes_and_refuses_another_models_repository(train_cache, tiny_run, repo,
                                                              tmp_path):
    copy = tmp_path / "repo.h5"
    shutil.copy(repo, copy)
    summary = export_repository(train_cache, tiny_run, copy, ["mug", "nope"], progress=False)
    assert summary.skipped == ["mug"] and summary.exported == []
    assert "unknown object id 'nope'" in summary.failed["nope"]
    other = tmp_path / "other"
    train(train_cache, other, TrainConfig(steps=1, batch=1, size=64, workers=0, network=TINY,
                                          seed=1), progress=False)
    with pytest.raises(ExportError, match="another model"):
        export_repository(train_cache, other, copy, progress=False)


def test_template_on_grid_views_gives_the_pose_exactly(train_cache, tiny_run, repo, tmp_path):
    repos = read_repository(repo)
    from rgb2cad.cache.render_index import read_render_index
    from rgb2cad.cache.shards import Shard
    from rgb2cad.pipeline.export import pick_views

    views = {}
    for entry in read_render_index(train_cache):
        with Shard(entry.shard_path) as shard:
            views[entry.object_id] = pick_views(shard.array("cam_from_obj"),
                                                shard.array("distance"), 20).tolist()
    write_views_dataset(train_cache, tmp_path / "grid", kind="depth", views=views)
    out = tmp_path / "eval"
    result = CliRunner().invoke(cli, ["-q", "evaluate", "--dataset", f"views:{tmp_path / 'grid'}",
                                      "--repo", str(repo), "--model", str(tiny_run), "--method",
                                      "template", "--modality", "depth", "--out", str(out)])
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["template"]["overall"]["n"] == len(load_views(tmp_path / "grid")) >= 38
    assert metrics["template"]["overall"]["acc_pi6"] == 1.0
    assert metrics["template"]["overall"]["med_err"] < 1e-6
    assert len(repos) == 2


def test_estimate_and_evaluate_on_held_out_colour_views(train_cache, tiny_run, repo, tmp_path):
    data = write_views_dataset(train_cache, tmp_path / "views")
    inst = load_views(data)[0]
    (tmp_path / "cam.json").write_text(json.dumps({"cam_K": inst.K.ravel().tolist()}))
    bbox = ",".join(str(v) for v in inst.bbox)
    runner = CliRunner()
    result = runner.invoke(cli, ["-q", "estimate", str(inst.image), "--repo", str(repo),
                                 "--model", str(tiny_run), "--camera", str(tmp_path / "cam.json"),
                                 "--bbox", bbox, "--size", "128", "--out",
                                 str(tmp_path / "res.h5"), "--viz", str(tmp_path / "viz")])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout.splitlines()[0])
    assert {"image", "object_id", "R", "t", "azimuth", "elevation", "inplane", "inliers",
            "fit", "evidence", "ok"} <= set(record)
    assert 0.0 <= record["fit"] <= 1.0 and 0.0 <= record["evidence"] <= 1.0
    assert record["object_id"] in ("chair", "mug") and "runner_up" in record
    assert (tmp_path / "viz" / f"{inst.image.stem}.png").is_file()
    with h5py.File(tmp_path / "res.h5", "r") as f:
        assert f["R"].shape == (1, 3, 3) and f["object_id"][0].decode() == record["object_id"]
        assert f["fit"][0] == record["fit"] and f["evidence"][0] == record["evidence"]
        assert np.isnan(f["located_bbox"][0]).all()  # the box was given

    out, report = tmp_path / "eval", tmp_path / "report"
    result = runner.invoke(cli, ["-q", "evaluate", "--dataset", f"views:{data}", "--repo",
                                 str(repo), "--model", str(tiny_run), "--out", str(out),
                                 "--report", str(report), "--size", "128",
                                 # the templates are the estimate's above, and their own tests'
                                 "--template-candidates", "0"])
    assert result.exit_code == 0, result.output
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"ours", "template", "random"}
    for method in metrics.values():
        s = method["overall"]
        assert s["n"] == len(load_views(data))
        assert 0.0 <= s["acc_pi6"] <= 1.0 and 0.0 <= s["med_err"] <= np.pi
    assert "| ours | overall |" in (out / "metrics.md").read_text()
    assert (report / "index.html").is_file() and list((report / "overlays").glob("*.png"))


def test_estimate_takes_a_detectors_boxes_and_masks_per_photo(train_cache, tiny_run, repo,
                                                              tmp_path):
    """--detections: each detection of a photo is one estimate (best score first) with its
    box, mask and object; a photo without any is skipped; a rerun with --out skips the
    finished detections; the .h5 results keep which detection each row is."""
    from pycocotools import mask as coco_mask

    from rgb2cad.pipeline.estimate import CameraOptions, EstimateConfig, run_estimate

    data = write_views_dataset(train_cache, tmp_path / "views")
    first, second = load_views(data)[:2]
    (tmp_path / "cam.json").write_text(json.dumps({"cam_K": first.K.ravel().tolist()}))
    x0, y0, x1, y1 = first.bbox
    mask = np.zeros(cv2.imread(str(first.image)).shape[:2], np.uint8)
    mask[int(y0):int(y1) + 1, int(x0):int(x1) + 1] = 1
    rle = coco_mask.encode(np.asfortranarray(mask))
    detections = [
        {"image": first.image.name, "bbox": [x0, y0, x1 - x0, y1 - y0], "score": 0.4},
        {"image": str(first.image), "bbox": [x0, y0, x1 - x0, y1 - y0], "score": 0.9,
         "object_id": first.object_id,
         "segmentation": {"counts": rle["counts"].decode(), "size": list(mask.shape)}}]
    (tmp_path / "detections.json").write_text(json.dumps(detections))
    result = CliRunner().invoke(cli, [
        "-q", "estimate", str(first.image), str(second.image), "--repo", str(repo), "--model",
        str(tiny_run), "--camera", str(tmp_path / "cam.json"), "--size", "128",
        "--detections", str(tmp_path / "detections.json"), "--out", str(tmp_path / "res.h5")])
    assert result.exit_code == 0, result.output
    records = [json.loads(line) for line in result.stdout.splitlines()]
    assert [(r["detection"], r["detection_score"]) for r in records] == [(0, 0.9), (1, 0.4)]
    assert records[0]["object_id"] == first.object_id
    assert all(r["image"] == str(first.image) for r in records)
    with h5py.File(tmp_path / "res.h5", "r") as f:
        assert f["detection"][:].tolist() == [0, 1] and f["detection_score"][0] == 0.9
    again = run_estimate([first.image, second.image], tiny_run, repo,
                         EstimateConfig().replace(size=128),
                         CameraOptions(camera=tmp_path / "cam.json"),
                         out_path=tmp_path / "res.h5", detections=tmp_path / "detections.json")
    assert again.skipped == 2 and again.results == []
    refused = CliRunner().invoke(cli, [
        "-q", "estimate", str(first.image), "--repo", str(repo), "--model", str(tiny_run),
        "--camera", str(tmp_path / "cam.json"), "--bbox", "1,1,20,20",
        "--detections", str(tmp_path / "detections.json")])
    assert refused.exit_code == 1 and "--bbox or --detections" in refused.output


def test_bad_inputs_are_one_line_and_the_batch_goes_on(train_cache, tiny_run, repo, tmp_path):
    data = write_views_dataset(train_cache, tmp_path / "views")
    good = load_views(data)[0].image
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not an image")
    runner = CliRunner()
    base = ["-q", "estimate", "--repo", str(repo), "--model", str(tiny_run), "--K",
            "80,80,31.5,31.5", "--size", "128"]
    result = runner.invoke(cli, [*base, str(broken), str(good)])
    assert result.exit_code == 1
    lines = [json.loads(line) for line in result.stdout.splitlines()]
    assert not lines[0]["ok"] and "unreadable image" in lines[0]["reason"]
    assert lines[1]["object_id"] in ("chair", "mug")
    assert "broken.png: unreadable image" in result.stderr
    # Without a box the object is located first, where the keypoint map shows it.
    if "located_bbox" in lines[1]:
        x0, y0, x1, y1 = lines[1]["located_bbox"]
        assert 0 <= x0 < x1 <= 63 and 0 <= y0 < y1 <= 63
    result = runner.invoke(cli, [*base, str(good), "--no-locate"])
    assert result.exit_code == 0 and "located_bbox" not in json.loads(result.stdout)

    # A box outside the photo is refused before any work (the photo's header tells its size).
    result = runner.invoke(cli, [*base, str(good), "--bbox", "500,500,600,600"])
    assert result.exit_code == 1 and result.stdout == ""
    assert "lies outside the 64x64 image" in result.stderr

    result = runner.invoke(cli, [*base, str(good), "--object", "sofa"])
    assert result.exit_code == 1 and "unknown object id 'sofa'" in result.output
    assert len(result.output.strip().splitlines()) == 1

    other = tmp_path / "other"
    train(train_cache, other, TrainConfig(steps=1, batch=1, size=64, workers=0, network=TINY,
                                          seed=3), progress=False)
    result = runner.invoke(cli, ["-q", "estimate", "--repo", str(repo), "--model", str(other),
                                 "--K", "80,80,31.5,31.5", str(good)])
    assert result.exit_code == 1 and "exported with another model" in result.output


def test_evaluate_on_the_real_ycbv_photo(shared_dir, tmp_path):
    """The shared YCB-Video frame in BOP layout: the whole chain runs; accuracy is reported,
    not asserted (a tiny model on a coarse grid)."""
    from rgb2cad.pipeline.datasets import load_bop
    from rgb2cad.pipeline.render import RenderOptions, render_cache
    from rgb2cad.pipeline.render.config import RenderConfig

    bop = shared_dir / "data" / "real" / "ycbv"
    instances, models = load_bop(bop)
    assert len(instances) == 3 and {i.object_id for i in instances} == {
        "obj_000002", "obj_000005", "obj_000015"}
    for inst in instances:
        x0, y0, x1, y1 = inst.bbox
        assert 0 <= x0 < x1 <= 639 and 0 <= y0 < y1 <= 479
    cache = tmp_path / "cache"
    summary = render_cache(models, cache, RenderConfig(az_step_deg=60, el_step_deg=45, size=64,
                                                       distance_factors=(1.3,)),
                           RenderOptions(progress=False))
    assert summary.ok, summary.failed
    run = tmp_path / "run"
    train(cache, run, TrainConfig(mode="baseline-a", steps=4, batch=2, size=64, workers=0,
                                  network=TINY), progress=False)
    export_repository(cache, run, tmp_path / "repo.h5", progress=False)
    assert list_objects(tmp_path / "repo.h5") == ["obj_000002", "obj_000005", "obj_000015"]
    out = tmp_path / "eval"
    result = CliRunner().invoke(cli, ["-q", "evaluate", "--dataset", f"bop:{bop}", "--repo",
                                      str(tmp_path / "repo.h5"), "--model", str(run), "--out",
                                      str(out), "--size", "128", "--template-candidates", "0"])
    assert result.exit_code == 0, result.output
    print(result.output)  # the accuracy, for the log
    csv = (out / "bop_template.csv").read_text().splitlines()
    assert csv[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(csv) == 4
    assert len(csv[1].split(",")) == 7 and len(csv[1].split(",")[4].split()) == 9

    # Truncation from the annotation: the three objects lie wholly inside the photo, each
    # measured on its own (three instances share the image).
    result = CliRunner().invoke(cli, ["-q", "evaluate", "--dataset", f"bop:{bop}", "--repo",
                                      str(tmp_path / "repo.h5"), "--model", str(run), "--out",
                                      str(tmp_path / "untruncated"), "--size", "128",
                                      "--method", "random", "--max-outside", "0"])
    assert result.exit_code == 0, result.output
    rows = json.loads((tmp_path / "untruncated" / "results.json").read_text())
    assert sorted(r["object_id"] for r in rows) == ["obj_000002", "obj_000005", "obj_000015"]
    assert all(r["outside_frac"] == 0.0 for r in rows)

    # BOP's protocol: a target list and a detector's output (the annotated boxes as
    # detections, a box mask each, and a spurious lower-scored detection of the drill).
    from pycocotools import mask as coco_mask

    targets = [{"scene_id": 0, "im_id": 629, "obj_id": i.key["obj_id"], "inst_count": 1}
               for i in instances]
    detections = []
    for inst in instances:
        x0, y0, x1, y1 = inst.bbox
        mask = np.zeros((480, 640), np.uint8)
        mask[int(y0):int(y1) + 1, int(x0):int(x1) + 1] = 1
        rle = coco_mask.encode(np.asfortranarray(mask))
        detections.append({"scene_id": 0, "image_id": 629, "category_id": inst.key["obj_id"],
                           "score": 0.9, "bbox": [x0, y0, x1 - x0, y1 - y0], "time": 0.05,
                           "segmentation": {"counts": rle["counts"].decode(),
                                            "size": [480, 640]}})
    detections.append({**detections[-1], "score": 0.2, "bbox": [0, 0, 50, 50]})
    (tmp_path / "targets.json").write_text(json.dumps(targets))
    (tmp_path / "detections.json").write_text(json.dumps(detections))
    bop_out = tmp_path / "bop"
    result = CliRunner().invoke(cli, [
        "-q", "evaluate", "--dataset", f"bop:{bop}", "--repo", str(tmp_path / "repo.h5"),
        "--model", str(run), "--out", str(bop_out), "--size", "128",
        "--template-candidates", "0", "--targets", str(tmp_path / "targets.json"),
        "--detections", str(tmp_path / "detections.json"), "--method", "ours"])
    assert result.exit_code == 0, result.output
    assert "| ours | overall | 3 |" in result.output and "AR_MSSD" in result.output
    bop_scores = json.loads((bop_out / "metrics.json").read_text())["bop"]["ours"]
    assert bop_scores["overall"]["targets"] == 3
    assert 0.0 <= bop_scores["overall"]["ar_mssd"] <= bop_scores["overall"]["ar_mean"] * 2
    rows = (bop_out / "bop_ours.csv").read_text().splitlines()[1:]
    assert len(rows) == 3  # the best detection of each target, not the spurious one
    assert all(0.0 < float(r.split(",")[3]) <= 0.9 for r in rows)  # a confidence
    results = json.loads((bop_out / "results.json").read_text())
    assert all("segmentation" not in r and r["det_score"] == 0.9 for r in results)


def test_bop_depth_and_masks_are_read(shared_dir):
    from rgb2cad.pipeline.datasets import load_bop

    instances, _ = load_bop(shared_dir / "data" / "real" / "ycbv")
    depth = instances[0].read("depth")
    assert depth.shape == (480, 640) and 100 < np.median(depth[depth > 0]) < 3000  # mm
    rgb = instances[0].read("rgb")
    assert rgb.shape == (480, 640, 3)
    assert cv2 is not None


def test_lmo_dev_visibility_symmetries_and_selection(shared_dir):
    """The real development set as the issue describes it: 50 photos, 383 instances, of which
    166 at least half visible in every second frame; eggbox and glue have a symmetry."""
    from rgb2cad.pipeline.datasets import load_bop, select_instances

    instances, _ = load_bop(shared_dir / "data" / "real" / "lmo-dev")
    assert len(instances) == 383 and len({i.image for i in instances}) == 50
    assert all(0.0 <= i.key["visib_fract"] <= 1.0 for i in instances)
    assert len(select_instances(instances, 0.5, 2)) == 166
    assert len(select_instances(instances, 0.1)) < 383
    symmetric = {i.object_id for i in instances if i.symmetries is not None}
    assert symmetric == {"obj_000010", "obj_000011"}


def test_evaluation_in_two_processes_matches_one(train_cache, tiny_run, repo, tmp_path):
    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.pipeline.evaluate import run_evaluation

    views = load_views(write_views_dataset(train_cache, tmp_path / "views"))
    repos, model = read_repository(repo), load_model(tiny_run)
    one = run_evaluation(views, repos, model, ("template", "random"), progress=False)
    two = run_evaluation(views, repos, model, ("template",), progress=False, workers=2)
    assert len(two["template"]) == len(one["template"]) == len(views)
    for a, b in zip(one["template"], two["template"], strict=True):
        assert a.instance.image == b.instance.image
        np.testing.assert_allclose(a.cam_from_obj, b.cam_from_obj)


# A 256 px network input: 16 x 16 cells of 16 px.
def test_of_a_catalogue_only_the_objects_in_doubt_are_searched(train_cache, tiny_run, repo,
                                                               tmp_path):
    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.pipeline.estimate import EstimateConfig, photo_features
    from rgb2cad.pipeline.estimate.estimator import _solve_candidates
    from rgb2cad.pipeline.estimate.matching import match_object
    from rgb2cad.pipeline.estimate.outline import OutlineCache
    from rgb2cad.pipeline.estimate.solve import solve_object

    inst = load_views(write_views_dataset(train_cache, tmp_path / "views"))[0]
    repos, model = read_repository(repo), load_model(tiny_run)
    # Without edges and templates: the bookkeeping is what is tested, and it is quicker.
    config = EstimateConfig(size=128).replace(edges__candidates=0)
    features = photo_features(model, inst.read("rgb"), inst.K, inst.bbox, config)
    matched = [match_object(features, r, config.matching) for r in repos.values()]
    outlines = OutlineCache()
    cheap = {m.repo.object_id: solve_object(features, m, inst.K,
                                            config.replace(search__candidates=0), outlines)
             for m in matched}
    full = {m.repo.object_id: solve_object(features, m, inst.K, config, outlines)
            for m in matched}
    best = max(cheap, key=lambda o: (cheap[o].ok, cheap[o].score))
    other = next(o for o in cheap if o != best)
    # Only the best cheap fit is in doubt at 1.0: it alone is searched, and ranks first.
    found = _solve_candidates(features, matched, inst.K,
                              config.replace(catalogue__search_doubt=1.0), outlines)
    assert [r.object_id for r in found] == [best, other]
    np.testing.assert_allclose(found[0].cam_from_obj, full[best].cam_from_obj)
    np.testing.assert_allclose(found[1].cam_from_obj, cheap[other].cam_from_obj)
    # At 0 every candidate is searched, as before.
    every = _solve_candidates(features, matched, inst.K,
                              config.replace(catalogue__search_doubt=0.0), outlines)
    for r in every:
        np.testing.assert_allclose(r.cam_from_obj, full[r.object_id].cam_from_obj)


def test_an_estimate_holds_blas_to_one_thread_and_gives_it_back(train_cache, tiny_run, repo,
                                                                 monkeypatch):
    from threadpoolctl import ThreadpoolController

    import rgb2cad.pipeline.estimate.estimator as estimator_module
    from rgb2cad.images import read_image
    from rgb2cad.pipeline.estimate import EstimateConfig, Estimator

    blas = ThreadpoolController().select(user_api="blas")
    if not blas.lib_controllers:
        pytest.skip("numpy here has no BLAS that threadpoolctl sees")
    inst = load_views(write_views_dataset(train_cache, train_cache.parent / "blas_views"))[0]
    seen = []
    inner = estimator_module.estimate_image

    def recording(*args, **kwargs):
        seen.append([lib.num_threads for lib in ThreadpoolController()
                     .select(user_api="blas").lib_controllers])
        return inner(*args, **kwargs)

    monkeypatch.setattr(estimator_module, "estimate_image", recording)
    estimator = Estimator.load(tiny_run, repo, EstimateConfig().replace(templates__candidates=0))
    with blas.limit(limits=2):
        before = [lib.num_threads for lib in blas.lib_controllers]
        result = estimator.estimate(read_image(inst.image), inst.K, inst.bbox, inst.object_id)
        after = [lib.num_threads for lib in ThreadpoolController()
                 .select(user_api="blas").lib_controllers]
    assert result.inliers > 0
    # (a BLAS built for one thread, as OpenCV's own may be, stays at 1 throughout)
    assert max(before) == 2 and seen == [[1] * len(before)] and after == before
