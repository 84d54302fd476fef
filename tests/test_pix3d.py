"""Pix3D's conventions on an example made with our own renderer (no Pix3D image is here).

The example follows docs/formats.md: f_px = focal_length * W / 32, principal point at the
image centre, and Pix3D's camera (+x left, +y up, +z forward) = diag(-1, -1, 1) x OpenCV's.
"""

import json

import cv2
import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from conftest import TINY_CONFIG

from rgb2cad.cache.shards import PAIRS, Shard, check_shard
from rgb2cad.cli import main as cli
from rgb2cad.geometry.crop import bbox_of_mask
from rgb2cad.geometry.silhouette import silhouette_mask as silhouette
from rgb2cad.pipeline.datasets import CV_FROM_PIX3D, load_pix3d
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render.appearance import RGBDConfig
from rgb2cad.pipeline.render.builtin_objects import builtin_mesh


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.fixture(scope="module")
def fake_pix3d(tmp_path_factory):
    root = tmp_path_factory.mktemp("pix3d")
    model_dir = root / "model" / "chair" / "toy_chair"
    model_dir.mkdir(parents=True)
    builtin_mesh("chair").export(model_dir / "model.obj")
    cache = root.parent / f"{root.name}_cache"
    rgbd = RGBDConfig(views=3, size=128, samples=2, clutter=0, seed=5)
    summary = render_cache(root / "model", cache, TINY_CONFIG, RenderOptions(progress=False),
                           rgbd=rgbd)
    assert summary.ok, summary.failed
    (root / "img" / "chair").mkdir(parents=True)
    (root / "mask" / "chair").mkdir(parents=True)
    entries = []
    with Shard(next((cache / "rgbd").glob("*.h5"))) as shard:
        K, poses = shard.K, shard.array("cam_from_obj")
        for v in range(3):
            mask = shard.depth(v) > 0
            cv2.imwrite(str(root / "img" / "chair" / f"{v:04d}.png"), shard.rgb(v)[..., ::-1])
            cv2.imwrite(str(root / "mask" / "chair" / f"{v:04d}.png"), mask.astype(np.uint8) * 255)
            pix3d_pose = CV_FROM_PIX3D @ poses[v]  # the flip is its own inverse
            entries.append({
                "img": f"img/chair/{v:04d}.png", "mask": f"mask/chair/{v:04d}.png",
                "category": "chair", "img_size": [128, 128],
                "focal_length": K[0, 0] * 32 / 128, "rot_mat": pix3d_pose[:3, :3].tolist(),
                "trans_mat": pix3d_pose[:3, 3].tolist(), "bbox": list(bbox_of_mask(mask)),
                "model": "model/chair/toy_chair/model.obj", "truncated": False,
                "occluded": v == 2, "slightly_occluded": False})
    (root / "pix3d.json").write_text(json.dumps(entries))
    return root


def test_pix3d_annotation_projects_the_model_onto_its_mask(fake_pix3d):
    instances, model_dir = load_pix3d(fake_pix3d)
    assert len(instances) == 2  # the occluded one is not in the paper's test set
    assert len(load_pix3d(fake_pix3d, clean_only=False)[0]) == 3
    mesh = trimesh.load(model_dir / "chair" / "toy_chair" / "model.obj", force="mesh")
    for inst in instances:
        assert inst.object_id == "chair/toy_chair/model"
        np.testing.assert_allclose(inst.K[:2, 2], [63.5, 63.5])
        mask = cv2.imread(str(fake_pix3d / inst.key["img"].replace("img", "mask")), 0) > 0
        drawn = silhouette(mesh.vertices, mesh.faces, inst.K, inst.cam_from_obj, 128, 128)
        # The rasterised outline covers the mask and stays within a pixel of it (a wrong axis
        # or a mirrored principal point moves it by far more on this thin-legged chair).
        grown = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert (mask & ~drawn).sum() <= 0.01 * mask.sum()
        assert (drawn & ~grown).sum() <= 0.01 * drawn.sum()
        assert iou(drawn, mask) > 0.75


def test_pix3d_training_pairs_align_photo_and_rendered_depth(fake_pix3d, tmp_path):
    from rgb2cad.pipeline.render.pix3d_pairs import render_pix3d_pairs

    shards = render_pix3d_pairs(fake_pix3d, tmp_path / "pairs", size=64, progress=False)
    assert len(shards) == 1 and check_shard(shards[0], PAIRS) is None
    with Shard(shards[0]) as shard:
        assert shard.num_views == 3 and shard.K.shape == (3, 3, 3)
        for v in range(3):
            photo_object = shard.rgb(v).astype(int).sum(-1) > 0  # clutter-free: object + world
            assert shard.rgb(v).shape == (64, 64, 3)
            rendered = shard.depth(v) > 0
            assert rendered.mean() > 0.05 and photo_object.mean() > 0.05
    # A second call finds the shard instead of rendering again.
    assert render_pix3d_pairs(fake_pix3d, tmp_path / "pairs", size=64, progress=False) == shards


def test_train_with_pix3d_pairs(fake_pix3d, train_cache, tmp_path):
    import shutil

    cache = tmp_path / "cache"
    shutil.copytree(train_cache, cache)
    # Training reads pairs shards only: without them it says which command renders them.
    args = ["-q", "train", "--cache", str(cache), "--out", str(tmp_path / "none"), "--backbone",
            "tiny", "--steps", "1", "--size", "64", "--workers", "0", "--rgbd",
            f"pix3d:{fake_pix3d}"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 1 and "rgb2cad render --pix3d-pairs" in result.output
    result = CliRunner().invoke(cli, ["-q", "render", "--pix3d-pairs", str(fake_pix3d),
                                      "--out", str(cache), "--size", "64"])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(cli, ["-q", "train", "--cache", str(cache), "--out",
                                      str(tmp_path / "run"), "--backbone", "tiny", "--steps",
                                      "3", "--size", "64", "--workers", "0", "--rgbd",
                                      f"pix3d:{fake_pix3d}", "--phases", "0,1,0"])
    assert result.exit_code == 0, result.output
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert all("local_l2_loss" in r for r in log)
    assert list((cache / "pix3d_pairs").glob("*.h5"))


def test_truncation_of_the_real_pix3d_photos_from_their_annotations(shared_dir):
    """What the annotations imply of truncation, which Pix3D leaves unknown outside its clean
    list: on the real dev photos the share of the model's silhouette outside the photo is 0
    where PROVENANCE.json measured none, within 0.06 of its figure elsewhere (its figures
    run higher on chairs, as pixels grown by half a pixel would make thin legs; how it drew
    them is not recorded), and --max-outside keeps just the photos at or below it."""
    from rgb2cad.pipeline.datasets import outside_fractions, select_untruncated

    root = shared_dir / "data" / "real" / "pix3d-dev"
    measured = json.loads((root / "PROVENANCE.json").read_text())["entries"]
    instances, models = load_pix3d(root)
    outside = outside_fractions(instances, models)
    assert len(outside) == len(instances) == 53
    for inst, share in zip(instances, outside, strict=True):
        expected = measured[inst.key["img"]]["outside_image_frac"]
        assert share <= 1e-3 if expected == 0 else abs(share - expected) < 0.06, inst.key["img"]
    truncated = {i.key["img"] for i, share in zip(instances, outside, strict=True)
                 if share > 0.05}
    assert {"img/chair/3471.jpeg", "img/chair/3640.jpeg", "img/sofa/0323.jpeg"} <= truncated
    kept = select_untruncated(instances, models, 0.05)
    assert {i.key["img"] for i in kept} == {i.key["img"] for i in instances} - truncated
    assert all(i.key["outside_frac"] <= 0.05 for i in kept)
