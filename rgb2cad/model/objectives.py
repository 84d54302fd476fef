"""From network outputs and a batch of quadruplets to the paper's losses.

The sampling (correspondences, triplets, C's keypoints) lives here; the loss formulas are the
pure functions of `losses.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rgb2cad.model.correspondence import cell_points, match_cells
from rgb2cad.model.losses import (
    consistency_loss,
    local_l2_loss,
    mask_loss,
    rel_pose_loss,
    triplet_loss,
)
from rgb2cad.model.transforms import invert_pose


@dataclass(frozen=True)
class ObjectiveConfig:
    match_threshold: float = 0.1  # nearest cell in 3D within this fraction of the object size
    negative_min: float = 0.2  # negatives lie at least this far (fraction of the size)
    triplets: int = 64  # anchors per pair
    top_k: int = 100  # at most this many of C's keypoints (p >= 0.5) are aligned by L_local_l2
    hard_negatives: bool = True  # the closest-in-descriptor of the far cells, else random


def flatten_cells(x: torch.Tensor) -> torch.Tensor:
    """(B, C, h, w) -> (B, h*w, C), cells row-major."""
    return x.flatten(2).transpose(1, 2)


def item_generator(generator: torch.Generator | list[torch.Generator], i: int) -> torch.Generator:
    """Item i's random stream: its own where one is given per item (the samples of a batch
    then draw the same however the batch is split across processes), else the batch's."""
    return generator[i] if isinstance(generator, (list, tuple)) else generator


def _sampled_triplets(f_anchor: torch.Tensor, f_target: torch.Tensor, matches, i: int,
                      cfg: ObjectiveConfig, generator: torch.Generator) -> torch.Tensor:
    """L_triplet of item i: anchors among its matched cells (f_anchor (N_a, D)), positives
    their matches and negatives target cells (f_target (N_b, D)) at least negative_min away
    in 3D, the closest in descriptor space with hard_negatives."""
    ok = matches.valid[i].nonzero().squeeze(1)
    if len(ok) == 0:
        return f_anchor.sum() * 0.0
    j = matches.index_b[i, ok]
    pick = torch.randperm(len(ok), generator=generator)[: cfg.triplets]
    anchors, positives = ok[pick], j[pick]
    dist = matches.dist_ab[i, anchors]  # (T, N_b)
    far = torch.isfinite(dist) & (dist > cfg.negative_min)
    has_neg = far.any(dim=1)
    anchors, positives, dist, far = (anchors[has_neg], positives[has_neg], dist[has_neg],
                                     far[has_neg])
    if len(anchors) == 0:
        return f_anchor.sum() * 0.0
    f_a = f_anchor[anchors]
    if cfg.hard_negatives:
        with torch.no_grad():
            feat = torch.cdist(f_a, f_target).masked_fill(~far, float("inf"))
        negatives = feat.argmin(dim=1)
    else:
        noise = torch.rand(far.shape, generator=generator).masked_fill(~far, -1.0)
        negatives = noise.argmax(dim=1)
    rows = torch.arange(len(anchors))
    return triplet_loss(f_a, f_target[positives], f_target[negatives],
                        matches.distance[i, anchors], dist[rows, negatives])


def depth_pair_losses(out_a: dict, out_b: dict, batch: dict, cfg: ObjectiveConfig,
                      generator: torch.Generator | list[torch.Generator],
                      ) -> dict[str, torch.Tensor]:
    """L_triplet, L_rel_pose and the mask loss of branches A and B (means over the batch)."""
    pa, va = cell_points(batch["depth_a"], batch["K_a"])
    pb, vb = cell_points(batch["depth_b"], batch["K_b"])
    b_from_a = batch["pose_b"] @ invert_pose(batch["pose_a"])
    matches = match_cells(pa, va, pb, vb, b_from_a, batch["size"].view(-1), cfg.match_threshold)
    desc_a, desc_b = flatten_cells(out_a["desc"]), flatten_cells(out_b["desc"])
    prob_a, prob_b = out_a["prob"].flatten(1), out_b["prob"].flatten(1)
    rel, trip = [], []
    for i in range(pa.shape[0]):
        ok = matches.valid[i].nonzero().squeeze(1)
        j = matches.index_b[i, ok]
        weights = prob_a[i, ok] + prob_b[i, j]
        rel.append(rel_pose_loss(matches.points_a[i, ok], matches.points_b[i, j], weights))
        trip.append(_sampled_triplets(desc_a[i], desc_b[i], matches, i, cfg,
                                      item_generator(generator, i)))
    logits_ab = torch.cat([flatten_cells(out_a["logits"]), flatten_cells(out_b["logits"])])
    masks = torch.cat([va, vb])
    return {"triplet_loss": torch.stack(trip).mean(), "rel_pose_loss": torch.stack(rel).mean(),
            "mask_loss": mask_loss(logits_ab.reshape(-1, 2), masks.reshape(-1))}


def cross_view_loss(out_d: dict, out_a: dict, batch: dict, cfg: ObjectiveConfig,
                    generator: torch.Generator | list[torch.Generator]) -> torch.Tensor:
    """L_triplet between the photo branch and another viewpoint's depth: anchors are D's cells
    (located in 3D by C's aligned depth and its pose `pose_c`), positives and negatives are
    A's cells, A's descriptors being fixed targets. What estimation does, matching a photo
    to depth views rendered from elsewhere, is what this trains; it needs posed colour views."""
    pc, vc = cell_points(batch["depth_c"], batch["K_c"])
    pa, va = cell_points(batch["depth_a"], batch["K_a"])
    a_from_c = batch["pose_a"] @ invert_pose(batch["pose_c"])
    matches = match_cells(pc, vc, pa, va, a_from_c, batch["size"].view(-1), cfg.match_threshold)
    desc_d, desc_a = flatten_cells(out_d["desc"]), flatten_cells(out_a["desc"]).detach()
    return torch.stack([_sampled_triplets(desc_d[i], desc_a[i], matches, i, cfg,
                                          item_generator(generator, i))
                        for i in range(pc.shape[0])]).mean()


def transfer_losses(out_c: dict, out_d: dict, cfg: ObjectiveConfig,
                    all_cells: bool = False) -> dict[str, torch.Tensor]:
    """L_local_l2 at C's predicted keypoints (every cell with all_cells) and L_consistency;
    C's outputs are targets, gradients reach D only."""
    desc_c, desc_d = flatten_cells(out_c["desc"]).detach(), flatten_cells(out_d["desc"])
    prob_c = out_c["prob"].flatten(1).detach()
    if all_cells:
        local = local_l2_loss(desc_d.reshape(-1, desc_d.shape[-1]),
                              desc_c.reshape(-1, desc_c.shape[-1]))
    else:
        # C's predicted keypoints: its top-k cells that its KPN calls keypoints (p >= 0.5);
        # the top-k alone where it calls none.
        k = min(cfg.top_k, prob_c.shape[1])
        top = torch.zeros_like(prob_c, dtype=torch.bool)
        top.scatter_(1, prob_c.topk(k, dim=1).indices, True)
        chosen = top & (prob_c >= 0.5)
        chosen = torch.where(chosen.any(dim=1, keepdim=True), chosen, top)
        # A mean per image, then over images: every loss is a mean of per-image terms, so
        # a batch split across processes (DDP) averages to the same gradient.
        local = torch.stack([local_l2_loss(desc_d[i][chosen[i]], desc_c[i][chosen[i]])
                             for i in range(desc_d.shape[0])]).mean()
    probs_c = torch.stack([1 - prob_c, prob_c], dim=-1).reshape(-1, 2)
    consistency = consistency_loss(flatten_cells(out_d["logits"]).reshape(-1, 2), probs_c)
    return {"local_l2_loss": local, "consistency_loss": consistency}


def keypoints_on_object(prob: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Fraction of the m top-scoring cells that lie on the object, m being the number of object
    cells of each view: 1 when the KPN ranks every object cell first, about the object's share
    of the image for random scores (a sign of collapse)."""
    mask = (depth[:, 8::16, 8::16] > 0).flatten(1)
    order = prob.flatten(1).argsort(dim=1, descending=True)
    ranked = mask.gather(1, order)
    m = mask.sum(1, keepdim=True)
    hits = (ranked & (torch.arange(mask.shape[1], device=mask.device)[None] < m)).sum(1)
    return (hits.float() / m.squeeze(1).clamp_min(1)).mean()
