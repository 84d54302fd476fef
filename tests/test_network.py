"""Network pieces: RoI pooling, encodings, correspondences, branch initialisation."""

import numpy as np
import pytest
import torch

from rgb2cad.geometry.camera import intrinsics_from_fov
from rgb2cad.geometry.viewpoint import look_at_pose
from rgb2cad.model.backbones import WeightsError, build_backbone
from rgb2cad.model.correspondence import cell_points, match_cells
from rgb2cad.model.encoding import depth_to_normals
from rgb2cad.model.network import NetworkConfig, QuadrupletNet, roi_pool_cells


def test_roi_pooling_of_a_32px_box_averages_the_neighbouring_cells():
    features = torch.arange(16.0).view(1, 1, 4, 4)
    pooled = roi_pool_cells(features, box=32, bins=2, samples=1)
    # Bin centres of the box around cell (1, 1) lie half a cell up-left, up-right, ...
    torch.testing.assert_close(pooled[0, :, 1, 1], torch.tensor([2.5, 3.5, 6.5, 7.5]))


@pytest.mark.parametrize("backbone", ["tiny", "efficientnet-lite0"])
def test_branch_outputs_and_d_starts_as_a_copy_of_the_depth_network(backbone):
    net = QuadrupletNet(NetworkConfig(backbone=backbone, descriptor_dim=128))
    for (name, a), (_, b) in zip(net.depth_net.state_dict().items(),
                                 net.rgb_net.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, msg=name)
    assert net.depth_net.backbone is not net.rgb_net.backbone
    out = net.depth_net(torch.randn(2, 3, 64, 96))
    assert out["logits"].shape == (2, 2, 4, 6) and out["prob"].shape == (2, 4, 6)
    assert out["desc"].shape == (2, 128, 4, 6)
    torch.testing.assert_close(out["desc"].norm(dim=1), torch.ones(2, 4, 6))


def test_efficientnet_weights_are_imagenet_not_random():
    a = build_backbone("efficientnet-lite0")
    b = build_backbone("efficientnet-lite0")
    torch.testing.assert_close(a._conv_stem.weight, b._conv_stem.weight)
    assert float(a._bn0.running_var.mean()) != 1.0  # trained statistics


def test_missing_weights_file_is_a_clear_error(tmp_path):
    with pytest.raises(WeightsError, match="weights file not found"):
        build_backbone("vgg16", tmp_path / "vgg16.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a torch file")
    with pytest.raises(WeightsError, match="cannot load weights"):
        build_backbone("vgg16", tmp_path / "junk.pth")


def test_vgg16_loads_a_torchvision_state_dict(tmp_path):
    net = build_backbone("vgg16", pretrained=False)
    state = {f"features.{k}": v + 1 for k, v in net.features.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(1)
    torch.save(state, tmp_path / "vgg16.pth")
    loaded = build_backbone("vgg16", tmp_path / "vgg16.pth")
    torch.testing.assert_close(loaded.features[0].weight, state["features.0.weight"])


def test_normals_of_a_plane_facing_the_camera():
    K = torch.tensor(intrinsics_from_fov(32, 60.0))[None].float()
    depth = torch.full((1, 32, 32), 2.0)
    depth[0, :, :4] = 0.0
    normals = depth_to_normals(depth, K)
    torch.testing.assert_close(normals[0, :, 10, 10], torch.tensor([0.0, 0.0, -1.0]))
    assert float(normals[0, :, :, :5].abs().sum()) == 0.0  # background and its border


def test_cells_match_themselves_under_the_identity_and_follow_a_known_motion():
    K = torch.tensor(intrinsics_from_fov(64, 60.0))[None].float()
    depth = torch.full((1, 64, 64), 3.0)
    pa, va = cell_points(depth, K)
    assert pa.shape == (1, 16, 3) and bool(va.all())
    eye = torch.eye(4)[None]
    m = match_cells(pa, va, pa, va, eye, torch.tensor([1.0]), 0.05)
    assert torch.equal(m.index_b[0], torch.arange(16)) and bool(m.valid.all())
    # B's camera sees every point one cell pitch (16 px at depth 3) further left.
    pitch = 16 * 3.0 / float(K[0, 0, 0])
    b_from_a = torch.eye(4)[None]
    b_from_a[0, 0, 3] = -pitch
    m = match_cells(pa, va, pa, va, b_from_a, torch.tensor([1.0]), 0.01)
    grid = torch.arange(16).view(4, 4)
    assert torch.equal(m.index_b[0].view(4, 4)[:, 1:], grid[:, :-1])
    assert not bool(m.valid[0].view(4, 4)[:, 0].any())  # left column leaves the view


def test_look_at_pose_keeps_float64():
    assert look_at_pose(np.zeros(3), 1.0, 0.0, 0.0).dtype == np.float64
