"""Each loss against a hand-computed value; Procrustes against a known pose."""

import numpy as np
import pytest
import torch

from rgb2cad.geometry.viewpoint import rotation_from_angles
from rgb2cad.model.losses import (
    consistency_loss,
    local_l2_loss,
    mask_loss,
    rel_pose_loss,
    triplet_loss,
    weighted_procrustes,
)


def test_procrustes_recovers_a_known_pose_exactly_with_finite_gradients():
    g = torch.Generator().manual_seed(0)
    p = torch.randn(20, 3, generator=g, dtype=torch.float64)
    R0 = torch.tensor(rotation_from_angles(0.4, -0.3, 1.1))
    t0 = torch.tensor([0.1, -2.0, 3.0], dtype=torch.float64)
    q = p @ R0.T + t0
    w = torch.rand(20, generator=g, dtype=torch.float64).requires_grad_()
    p.requires_grad_()
    R, t, ok = weighted_procrustes(p, q, w)
    assert ok
    torch.testing.assert_close(R, R0, atol=1e-10, rtol=0)
    torch.testing.assert_close(t, t0, atol=1e-10, rtol=0)
    (R.sum() + t.sum()).backward()
    assert torch.isfinite(w.grad).all() and torch.isfinite(p.grad).all()


def test_procrustes_never_returns_a_reflection():
    p = torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], dtype=torch.float64)
    q = p * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)  # the mirror image
    R, _, _ = weighted_procrustes(p, q, torch.ones(4, dtype=torch.float64))
    assert torch.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("points", [
    [[0.0, 0, 0], [1, 0, 0]],  # two points
    [[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]],  # collinear: rank 1
    [[1.0, 1, 1]] * 4,  # coincident: rank 0
])
def test_degenerate_rel_pose_is_finite_with_finite_gradients(points):
    p = torch.tensor(points)
    q = p + 0.1
    w = torch.full((len(points),), 0.5, requires_grad=True)
    loss = rel_pose_loss(p, q, w)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(w.grad).all()
    _, _, ok = weighted_procrustes(p, q, w.detach())
    assert not ok


def test_rel_pose_loss_hand_computed():
    # q stretches p along x by 1.2: by symmetry the best fit is R = I, t = 0, leaving
    # residuals 0.2^2 at the two x points: loss = (0.04 + 0.04 + 0 + 0) / 4 = 0.02, and
    # d loss / d w_i = g_i / 4 (envelope theorem).
    p = torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=torch.float64)
    q = p.clone()
    q[:2, 0] *= 1.2
    w = torch.ones(4, dtype=torch.float64, requires_grad=True)
    loss = rel_pose_loss(p, q, w)
    loss.backward()
    assert float(loss.detach()) == pytest.approx(0.02)
    torch.testing.assert_close(w.grad, torch.tensor([0.01, 0.01, 0, 0], dtype=torch.float64))


def test_rel_pose_loss_alone_is_minimised_by_zero_scores():
    p = torch.randn(10, 3, generator=torch.Generator().manual_seed(1))
    q = p + 0.05 * torch.randn(10, 3, generator=torch.Generator().manual_seed(2))
    assert float(rel_pose_loss(p, q, torch.zeros(10))) == 0.0
    assert float(rel_pose_loss(p, q, torch.ones(10))) > 0.0


def test_triplet_loss_hand_computed():
    f_a = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    f_p = torch.tensor([[0.0, 1.0], [1.0, 0.0]])  # ||a-p||^2 = 2 and 0
    f_n = torch.tensor([[-1.0, 0.0], [0.0, 1.0]])  # ||a-n||^2 = 4 and 2
    d_p, d_n = torch.tensor([0.0, 0.1]), torch.tensor([0.5, 0.4])  # margins 0.5 and 0.3
    # max(0, 2 - 4 + 0.5) = 0 and max(0, 0 - 2 + 0.3) = 0; then make the first one violate.
    assert float(triplet_loss(f_a, f_p, f_n, d_p, d_n)) == 0.0
    d_n = torch.tensor([2.5, 0.4])  # margin 2.5: 2 - 4 + 2.5 = 0.5 -> mean 0.25
    assert float(triplet_loss(f_a, f_p, f_n, d_p, d_n)) == pytest.approx(0.25)


def test_local_l2_loss_hand_computed_and_reaches_d_only():
    f_c = torch.tensor([[1.0, 0.0], [0.0, 1.0]], requires_grad=True)
    f_d = torch.tensor([[0.0, 1.0], [0.0, 1.0]], requires_grad=True)
    loss = local_l2_loss(f_d, f_c)  # (sqrt(2) + 0) / 2
    loss.backward()
    assert float(loss.detach()) == pytest.approx(np.sqrt(2) / 2)
    assert f_c.grad is None and f_d.grad is not None


def test_consistency_loss_hand_computed():
    logits_d = torch.log(torch.tensor([[0.5, 0.5], [0.9, 0.1]]))
    prob_c = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    # -(log 0.5 + log 0.1) / 2
    expected = -(np.log(0.5) + np.log(0.1)) / 2
    assert float(consistency_loss(logits_d, prob_c)) == pytest.approx(expected, rel=1e-6)


def test_mask_loss_hand_computed():
    logits = torch.log(torch.tensor([[0.2, 0.8], [0.6, 0.4]]))
    mask = torch.tensor([True, False])
    assert float(mask_loss(logits, mask)) == pytest.approx(-(np.log(0.8) + np.log(0.6)) / 2)
