"""The paper's losses as pure functions of tensors (section 3), plus the mask loss.

Shapes: N correspondences or cells, D descriptor dimensions. Descriptors are unit vectors;
3D points are in units of the object's size (docs/method.md).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

_RANK_TOL = 1e-6


def weighted_procrustes(p: torch.Tensor, q: torch.Tensor, w: torch.Tensor):
    """R (3, 3), t (3,) minimising sum_i w_i ||R p_i + t - q_i||^2 over rotations (SVD,
    reflections excluded), and whether the problem was well posed.

    Args:
        p, q: (N, 3) corresponding points; w: (N,) non-negative weights.
    Returns:
        (R, t, ok). When the weighted covariance is rank deficient or has repeated singular
        values (fewer than 3 effective points, collinear points), the SVD's gradient is
        unbounded; R is then returned without gradient and ok is False.
    """
    w_sum = w.sum().clamp_min(1e-12)
    p_mean = (w[:, None] * p).sum(0) / w_sum
    q_mean = (w[:, None] * q).sum(0) / w_sum
    H = ((p - p_mean) * w[:, None]).T @ (q - q_mean)  # (3, 3)
    with torch.no_grad():
        s = torch.linalg.svdvals(H)
        scale = s[0].clamp_min(1e-30)
        gaps = torch.stack([s[0] - s[1], s[1] - s[2], s[2]]) / scale
        ok = bool(torch.isfinite(s).all() and s[0] > 1e-30 and (gaps[:2] > _RANK_TOL).all()
                  and s[1] / scale > _RANK_TOL)
    if not ok:
        H = H.detach()
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.T
    sign = torch.sign(torch.det(V @ U.T)).detach()
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    D = torch.diag(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign]))
    R = V @ D @ U.T
    t = q_mean - R @ p_mean
    return R, t, ok


def rel_pose_loss(p: torch.Tensor, q: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """L_rel_pose = 1/n sum_i w_i ||R p_i + t - q_i||^2 with (R, t) the weighted Procrustes fit.

    Args:
        p: (N, 3) points of A's cells in A's camera frame; q: (N, 3) their matches in B's;
        w: (N,) weights s_i^A + s_i^B.
    (R, t) minimise the weighted sum, so by the envelope theorem the loss's gradient with
    respect to w is exactly g_i / n with (R, t) held fixed: the fit is detached, which keeps
    gradients finite in every degenerate case. Fewer than 3 correspondences give 0.
    """
    if p.shape[0] < 3 or not torch.isfinite(w).all():
        return (w * 0.0).sum()
    with torch.no_grad():
        R, t, _ = weighted_procrustes(p, q, w.detach().clamp_min(0) + 1e-9)
    g = ((p @ R.T + t - q) ** 2).sum(-1)
    return (w * g).mean()


def triplet_loss(f_a: torch.Tensor, f_p: torch.Tensor, f_n: torch.Tensor,
                 d_p: torch.Tensor, d_n: torch.Tensor) -> torch.Tensor:
    """L_triplet = 1/N sum_i max(0, ||f_a - f_p||^2 - ||f_a - f_n||^2 + m_i), m_i = D_n - D_p.

    Args:
        f_a, f_p, f_n: (N, D) unit descriptors of anchors, positives, negatives;
        d_p, d_n: (N,) 3D distances anchor-positive and anchor-negative in object-size units.
    """
    if f_a.shape[0] == 0:
        return f_a.sum() * 0.0
    margin = d_n - d_p
    pos = ((f_a - f_p) ** 2).sum(-1)
    neg = ((f_a - f_n) ** 2).sum(-1)
    return F.relu(pos - neg + margin).mean()


def local_l2_loss(f_d: torch.Tensor, f_c: torch.Tensor) -> torch.Tensor:
    """L_local_l2 = 1/k sum_i ||f_d_i - f_c_i||, with C's descriptors (k, D) fixed targets:
    gradients reach branch D only."""
    if f_d.shape[0] == 0:
        return f_d.sum() * 0.0
    return (f_d - f_c.detach()).norm(dim=-1).mean()


def consistency_loss(logits_d: torch.Tensor, prob_c: torch.Tensor) -> torch.Tensor:
    """L_consistency = -1/n sum_i y_i^C . log y_i^D over cells.

    Args:
        logits_d: (N, 2) branch D's KPN scores; prob_c: (N, 2) branch C's probabilities,
        detached (the targets).
    """
    return -(prob_c.detach() * F.log_softmax(logits_d, dim=-1)).sum(-1).mean()


def mask_loss(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Multinomial logistic loss of KPN scores (N, 2) against the rendered object mask (N,)."""
    return F.cross_entropy(logits, mask.long())
