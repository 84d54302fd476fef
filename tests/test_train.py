"""Training with real (tiny) networks on a real (tiny) render cache."""

import json
import shutil

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rgb2cad.cli import main as cli
from rgb2cad.model.checkpoint import load_model
from rgb2cad.model.data import QuadrupletDataset, SyntheticRGBD
from rgb2cad.model.network import NetworkConfig
from rgb2cad.model.objectives import ObjectiveConfig
from rgb2cad.model.train import TrainConfig, TrainError, train, train_step

TINY_NET = NetworkConfig(backbone="tiny", descriptor_dim=64, kpn_channels=32)


def tiny_config(**kw):
    # The tiny backbone starts from random weights: the paper's rate suits it (the default,
    # lower, rate protects pretrained features).
    base = dict(steps=8, batch=2, size=64, workers=0, network=TINY_NET, checkpoint_every=4,
                lr=1e-3)
    return TrainConfig(**{**base, **kw})


def read_log(run):
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


def test_quadruplets_have_the_documented_shapes_and_pair_angles(train_cache):
    ds = QuadrupletDataset(train_cache, 64, 10, rgbd=SyntheticRGBD(train_cache))
    for i in range(5):
        s = ds[i]
        assert s["depth_a"].shape == s["depth_c"].shape == (64, 64)
        assert s["rgb_d"].shape == (64, 64, 3) and s["rgb_d"].dtype == torch.uint8
        rel = s["pose_a"][:3, :3].T @ s["pose_b"][:3, :3]
        angle = np.arccos(np.clip((float(torch.trace(rel)) - 1) / 2, -1, 1))
        assert np.pi / 12 - 1e-6 <= angle <= np.pi / 3 + 1e-6
    assert torch.equal(ds[3]["depth_a"], ds[3]["depth_a"])  # item i is reproducible


def test_alternate_step_two_trains_branch_d_only(train_cache):
    from rgb2cad.model.network import QuadrupletNet

    config = tiny_config()
    net = QuadrupletNet(TINY_NET)
    ds = QuadrupletDataset(train_cache, 64, 4, rgbd=SyntheticRGBD(train_cache))
    batch = {k: torch.stack([ds[i][k] for i in range(2)]) for k in ds[0]}
    batch = {k: v.float() if v.is_floating_point() else v for k, v in batch.items()}
    depth_before = {k: v.clone() for k, v in net.depth_net.state_dict().items()}
    rgb_before = {k: v.clone() for k, v in net.rgb_net.state_dict().items()}
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
    assert config.phase(4) == "transfer"
    losses = train_step(net, batch, config, "transfer", torch.Generator().manual_seed(0))
    assert set(losses) == {"local_l2_loss", "consistency_loss", "total_loss"}
    losses["total_loss"].backward()
    optimizer.step()
    for k, v in net.depth_net.state_dict().items():
        torch.testing.assert_close(v, depth_before[k], msg=k)  # parameters and BN statistics
    assert any(not torch.equal(v, rgb_before[k]) for k, v in net.rgb_net.state_dict().items())


def test_a_tiny_run_lowers_the_loss_and_keypoints_stay_on_the_object(train_cache, tmp_path):
    run = tmp_path / "run"
    # Random negatives: with hard ones the task gets harder as the descriptors improve, so the
    # loss is no measure of progress.
    config = tiny_config(mode="baseline-a", steps=60, size=96,
                         objective=ObjectiveConfig(hard_negatives=False))
    train(train_cache, run, config, progress=False)
    log = read_log(run)
    assert len(log) == 60 and all("total_loss" in r for r in log)
    first = np.mean([r["total_loss"] for r in log[:15]])
    last = np.mean([r["total_loss"] for r in log[-15:]])
    assert last < 0.8 * first
    # No collapse: the top-scoring cells are the object's (chance is its share of the image).
    assert np.mean([r["keypoints_on_object"] for r in log[-15:]]) > 0.75
    for name in ("config.json", "model.pt", "checkpoint.pt", "losses.png"):
        assert (run / name).is_file()
    model = load_model(run)
    assert model.rgb_branch == "depth_net"


def test_resume_continues_at_its_step(train_cache, tmp_path):
    run = tmp_path / "run"
    train(train_cache, run, tiny_config(steps=8), progress=False, stop_after=4)
    assert [r["step"] for r in read_log(run)] == [0, 1, 2, 3]
    with pytest.raises(TrainError, match="--resume"):
        train(train_cache, run, tiny_config(steps=8), progress=False)
    train(train_cache, run, tiny_config(steps=8), resume=True, progress=False)
    log = read_log(run)
    assert [r["step"] for r in log] == list(range(8))
    assert {r["phase"] for r in log} == {"depth", "transfer", "joint"}
    # A resumed run equals an uninterrupted one: same data order, same state.
    straight = tmp_path / "straight"
    train(train_cache, straight, tiny_config(steps=8), progress=False)
    assert [r["total_loss"] for r in read_log(straight)][4:] == pytest.approx(
        [r["total_loss"] for r in log][4:], rel=1e-4)


@pytest.mark.parametrize("mode", ["joint", "zdda"])
def test_other_modes_run(train_cache, tmp_path, mode):
    train(train_cache, tmp_path / mode, tiny_config(mode=mode, steps=3), progress=False)
    keys = set().union(*read_log(tmp_path / mode))
    if mode == "zdda":
        assert "local_l2_loss" in keys and "triplet_loss" not in keys
    else:
        assert {"triplet_loss", "rel_pose_loss", "local_l2_loss", "consistency_loss"} <= keys


def test_bad_inputs_are_one_line_errors(train_cache, tmp_path):
    runner = CliRunner()
    base = ["train", "--backbone", "tiny", "--steps", "2", "--size", "64", "--workers", "0"]
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(cli, [*base, "--cache", str(empty), "--out", str(tmp_path / "r1")])
    assert result.exit_code == 1 and "not a render cache" in result.output

    no_rgbd = tmp_path / "no_rgbd"
    shutil.copytree(train_cache, no_rgbd)
    index = json.loads((no_rgbd / "index.json").read_text())
    for entry in index["objects"].values():
        entry.pop("rgbd_shard")
    (no_rgbd / "index.json").write_text(json.dumps(index))
    result = runner.invoke(cli, [*base, "--cache", str(no_rgbd), "--out", str(tmp_path / "r2")])
    assert result.exit_code == 1 and "--rgbd-views" in result.output
    result = runner.invoke(cli, [*base, "--cache", str(no_rgbd), "--out", str(tmp_path / "r3"),
                                 "--mode", "baseline-a"])
    assert result.exit_code == 0, result.output  # baseline-a needs no RGB-D pairs

    result = runner.invoke(cli, [*base, "--cache", str(train_cache), "--out", str(tmp_path / "r4"),
                                 "--backbone", "vgg16", "--weights", str(tmp_path / "nope.pth")])
    assert result.exit_code == 1 and "weights file not found" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_keypoints_on_object_known_answers():
    from rgb2cad.model.objectives import keypoints_on_object

    depth = torch.zeros(2, 64, 64)
    depth[0, :32, :32] = 1.0  # 4 object cells of 16 in the first view
    depth[1, :16, :] = 1.0  # 4 in the second
    prob = torch.zeros(2, 4, 4)
    prob[0, :2, :2] = 1.0  # ranks the first view's object cells first: 1
    prob[1, 3, :] = 1.0  # ranks background first in the second view: 0
    assert float(keypoints_on_object(prob, depth)) == pytest.approx(0.5)


def test_train_with_a_folder_of_real_rgbd_pairs(train_cache, tmp_path):
    """folder:DIR pairs (here written from colour renders, in millimetres): A and B get sensor
    noise, so the run exercises that path too."""
    import cv2

    from rgb2cad.cache.render_index import read_render_index
    from rgb2cad.cache.shards import Shard
    from rgb2cad.model.data import FolderRGBD

    folder = tmp_path / "pairs"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    entry = read_render_index(train_cache)[0]
    with Shard(entry.rgbd_path) as shard:
        for v in range(3):
            cv2.imwrite(str(folder / "rgb" / f"{v}.png"), shard.rgb(v)[..., ::-1])
            cv2.imwrite(str(folder / "depth" / f"{v}.png"),
                        np.round(shard.depth(v) * 1000).astype(np.uint16))
        K = shard.K
    (folder / "camera.json").write_text(json.dumps({"cam_K": K.ravel().tolist(),
                                                    "depth_scale": 0.001}))
    source = FolderRGBD(folder)
    depth, K_read, rgb = source.get(0, None, None)
    assert rgb.shape == (64, 64, 3) and depth.max() < 10  # metres again
    np.testing.assert_allclose(K_read, K)
    ds = QuadrupletDataset(train_cache, 64, 4, rgbd=source)
    clean = QuadrupletDataset(train_cache, 64, 4, rgbd=SyntheticRGBD(train_cache))
    assert not torch.equal(ds[0]["depth_a"], clean[0]["depth_a"])  # sensor noise on A
    train(train_cache, tmp_path / "run", tiny_config(steps=3, rgbd=f"folder:{folder}",
                                                     phases=(0, 1, 0)), progress=False)
    assert len(read_log(tmp_path / "run")) == 3


def test_training_mode_and_use_compute_the_same_keypoints():
    """BatchNorm statistics stay frozen in training, so what was trained is what export and
    estimate compute (they run in eval mode)."""
    from rgb2cad.model.network import QuadrupletNet
    from rgb2cad.model.train import set_training

    net = QuadrupletNet(NetworkConfig(backbone="efficientnet-lite0", descriptor_dim=64))
    x = torch.zeros(2, 3, 64, 64)
    x[:, :, 16:48, 16:48] = torch.randn(2, 3, 32, 32)
    set_training(net, True)
    assert net.training and not net.depth_net.backbone._bn0.training
    trained = net.depth_net(x)["prob"]
    net.eval()
    torch.testing.assert_close(net.depth_net(x)["prob"], trained)


def test_steps_auto_grows_with_the_catalogue_and_is_fixed_when_the_run_starts(train_cache,
                                                                             tmp_path):
    from rgb2cad.model.train_config import AUTO_FLOOR, AUTO_FLOOR_OBJECTS, auto_steps

    assert auto_steps(1) == auto_steps(8) == auto_steps(22) == AUTO_FLOOR == 700
    assert AUTO_FLOOR_OBJECTS == 22
    assert auto_steps(23) == 800  # 700 x 23 / 22 = 731.8, up to 800
    assert auto_steps(44) == 1400 and auto_steps(100) == 3200  # 3181.8
    with pytest.raises(ValueError, match="at least one object"):
        auto_steps(0)
    for bad in ("many", 0, 2.5):
        with pytest.raises(ValueError, match="positive number or auto"):
            TrainConfig(steps=bad)
    run = tmp_path / "run"
    train(train_cache, run, tiny_config(steps="auto"), progress=False, stop_after=1)
    assert json.loads((run / "config.json").read_text())["steps"] == auto_steps(2)
    assert len(read_log(run)) == 1
    runner = CliRunner()
    help_text = runner.invoke(cli, ["train", "--help"]).output
    assert f"auto: {AUTO_FLOOR} up to {AUTO_FLOOR_OBJECTS} objects" in " ".join(help_text.split())
    base = ["train", "--backbone", "tiny", "--size", "64", "--workers", "0"]
    result = runner.invoke(cli, [*base, "--steps", "lots", "--cache", str(train_cache)])
    assert result.exit_code == 2 and "positive number or auto" in result.output
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(cli, ["-q", *base, "--cache", str(empty), "--out",
                                 str(tmp_path / "r")])
    assert result.exit_code == 1 and "not a render cache" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_init_starts_from_a_trained_run_with_its_network(train_cache, tiny_run, tmp_path):
    run = tmp_path / "run"
    # lr 0: the run keeps the weights it starts from, which must be tiny_run's trained ones
    # (neither ImageNet's nor a random draw), on tiny_run's network, not the default one.
    train(train_cache, run, TrainConfig(steps=1, batch=2, size=64, workers=0, lr=0.0,
                                        init=str(tiny_run)), progress=False)
    start, tuned = load_model(tiny_run).net, load_model(run).net
    assert tuned.config == start.config and start.config != NetworkConfig()
    for (name, a), b in zip(start.named_parameters(), tuned.parameters(), strict=True):
        assert torch.equal(a, b), name
    result = CliRunner().invoke(cli, ["-q", "train", "--cache", str(train_cache), "--out",
                                      str(tmp_path / "r"), "--init", str(train_cache)])
    assert result.exit_code == 1 and f"--init {train_cache}: no trained model" in \
        result.output and len(result.output.strip().splitlines()) == 1


def test_a_time_budget_stops_the_run_with_a_model(train_cache, tmp_path):
    run = tmp_path / "run"
    train(train_cache, run, tiny_config(steps=50), progress=False, max_seconds=0.0)
    assert len(read_log(run)) == 1
    assert (run / "model.pt").is_file() and (run / "checkpoint.pt").is_file()


def test_cross_view_quadruplets_pair_a_colour_view_with_a_nearby_grid_view(train_cache):
    from rgb2cad.geometry.viewpoint import geodesic_distance

    ds = QuadrupletDataset(train_cache, 64, 10, rgbd=SyntheticRGBD(train_cache), augment=False,
                           cross_view=True)
    from rgb2cad.cache.shards import Shard

    rgbd = SyntheticRGBD(train_cache)
    stored = []
    for path in rgbd.by_path:
        with Shard(path) as shard:
            stored += list(shard.array("cam_from_obj"))
    for i in range(6):
        s = ds[i]
        assert bool(s["cross"])
        pose_c = s["pose_c"].numpy()
        # pose_c is one of the colour views' poses, and A lies within 45 degrees of it.
        assert any(np.allclose(pose_c, pose) for pose in stored)
        assert geodesic_distance(s["pose_a"][:3, :3].numpy(), pose_c[:3, :3]) <= np.pi / 4 + 1e-6


def test_cross_view_loss_vanishes_when_d_describes_cells_as_a_describes_their_matches(
        train_cache):
    from rgb2cad.model.correspondence import cell_points, match_cells
    from rgb2cad.model.objectives import cross_view_loss
    from rgb2cad.model.transforms import invert_pose

    ds = QuadrupletDataset(train_cache, 128, 4, rgbd=SyntheticRGBD(train_cache), augment=False,
                           cross_view=True)
    batch = {k: torch.stack([ds[i][k] for i in range(4)]) for k in ds[0]}
    batch = {k: v.float() if v.is_floating_point() else v for k, v in batch.items()}
    g = torch.Generator().manual_seed(0)
    desc_a = torch.nn.functional.normalize(torch.randn(4, 512, 8, 8, generator=g), dim=1)
    pc, vc = cell_points(batch["depth_c"], batch["K_c"])
    pa, va = cell_points(batch["depth_a"], batch["K_a"])
    m = match_cells(pc, vc, pa, va, batch["pose_a"] @ invert_pose(batch["pose_c"]),
                    batch["size"].view(-1), ObjectiveConfig().match_threshold)
    assert m.valid.sum() > 8
    flat_a = desc_a.flatten(2)  # (B, D, 64)
    matched = torch.stack([flat_a[i][:, m.index_b[i]] for i in range(4)]).view(4, 512, 8, 8)
    cfg = ObjectiveConfig(hard_negatives=True)
    same = cross_view_loss({"desc": matched}, {"desc": desc_a}, batch, cfg, g)
    shuffled = matched.flatten(2)[:, :, torch.randperm(64, generator=g)].view(4, 512, 8, 8)
    other = cross_view_loss({"desc": shuffled}, {"desc": desc_a}, batch, cfg, g)
    assert float(same) == 0.0 and float(other) > 0.1


def test_cross_view_transfer_step_trains_branch_d_only(train_cache):
    from rgb2cad.model.network import QuadrupletNet

    config = tiny_config()
    net = QuadrupletNet(TINY_NET)
    ds = QuadrupletDataset(train_cache, 64, 4, rgbd=SyntheticRGBD(train_cache), cross_view=True)
    batch = {k: torch.stack([ds[i][k] for i in range(2)]) for k in ds[0]}
    batch = {k: v.float() if v.is_floating_point() else v for k, v in batch.items()}
    depth_before = {k: v.clone() for k, v in net.depth_net.state_dict().items()}
    losses = train_step(net, batch, config, "transfer", torch.Generator().manual_seed(0))
    assert set(losses) == {"local_l2_loss", "consistency_loss", "cross_view_loss", "total_loss"}
    assert float(losses["cross_view_loss"].detach()) > 0
    losses["total_loss"].backward()
    assert all(p.grad is None for p in net.depth_net.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.rgb_net.parameters())
    for k, v in net.depth_net.state_dict().items():
        torch.testing.assert_close(v, depth_before[k], msg=k)


@pytest.mark.parametrize("backbone", ["tiny", "efficientnet-lite0"])
def test_a_joint_step_gives_every_parameter_a_gradient(train_cache, backbone):
    """What lets DistributedDataParallel skip its search for unused parameters in the joint
    phase (train._step_module): one image a step, with a cross view, and every parameter of
    both branches gets a gradient."""
    from rgb2cad.model.network import QuadrupletNet

    net = QuadrupletNet(NetworkConfig(backbone=backbone, descriptor_dim=32), pretrained=False)
    ds = QuadrupletDataset(train_cache, 64, 4, rgbd=SyntheticRGBD(train_cache), cross_view=True)
    batch = {k: v[None].float() if v.is_floating_point() else v[None] for k, v in ds[0].items()}
    losses = train_step(net, batch, tiny_config(), "joint", torch.Generator().manual_seed(0))
    losses["total_loss"].backward()
    idle = [name for name, p in net.named_parameters() if p.requires_grad and p.grad is None]
    assert idle == []
    assert {"triplet_loss", "local_l2_loss", "total_loss"} <= set(losses)
