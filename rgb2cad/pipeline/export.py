"""`rgb2cad export`: descriptor repositories of a catalogue (the paper's test protocol).

For every object: 20 views of the render cache spread over the view sphere, branch A's top
100 keypoints of each (on the object), their descriptors and their 3D points in the CAD frame.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from rgb2cad.cache.render_index import CacheEntry, read_render_index
from rgb2cad.cache.repository import (
    ObjectRepository,
    list_objects,
    merge_parts,
    parts_dir,
    read_attrs,
    write_object,
)
from rgb2cad.cache.shards import Shard
from rgb2cad.geometry.camera import backproject_pixels
from rgb2cad.model.checkpoint import LoadedModel, load_model, model_sha256
from rgb2cad.model.data import object_size
from rgb2cad.model.encoding import encode_depth
from rgb2cad.pipeline.estimate.config import EstimateConfig
from rgb2cad.pipeline.estimate.outline import derive
from rgb2cad.pipeline.sharding import Share, file_cost, select_share

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExportConfig:
    views: int = 20  # repository views per object, spread over the sphere
    keypoints: int = 100  # top-scoring keypoints per view
    outline_faces: int = 20000  # mesh faces kept for overlay outlines
    # Store what estimation with its default settings derives from the outline mesh (coarse
    # meshes, edges, edge templates; pipeline.estimate.outline.derive), so that no process
    # spends its first photo of each object on them.
    derive: bool = True


class ExportError(RuntimeError):
    """An export that cannot run; the message names the file and the fix."""


def fibonacci_directions(n: int) -> np.ndarray:
    """n unit vectors (n, 3) spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def pick_views(cam_from_obj: np.ndarray, distance: np.ndarray, n: int) -> np.ndarray:
    """Indices of n cache views whose directions are nearest to n evenly spread directions,
    at the middle camera distance of the grid."""
    levels = np.unique(np.round(distance, 9))
    middle = levels[len(levels) // 2]
    candidates = np.flatnonzero(np.isclose(distance, middle, rtol=1e-6))
    # Direction from the object to the camera, in the object frame: -(third row of R).
    directions = -cam_from_obj[candidates, 2, :3]
    chosen: list[int] = []
    for target in fibonacci_directions(n):
        order = np.argsort(-(directions @ target))
        pick = next((c for c in candidates[order] if c not in chosen), candidates[order[0]])
        chosen.append(int(pick))
    return np.array(chosen)


@torch.no_grad()
def describe_depth_views(model: LoadedModel, depths: np.ndarray, K: np.ndarray,
                         poses: np.ndarray, keypoints: int):
    """Branch A on depth views (V, H, W): per view the top keypoints on the object.

    Returns descriptors (M, D), xyz (M, 3) in the object frame, view (M,), score (M,) and
    global descriptors (V, C) of each view cropped around the object exactly as a photo is
    (`estimate.photo_features`), so that the template baseline compares like with like.
    """
    from rgb2cad.geometry.crop import bbox_of_mask
    from rgb2cad.pipeline.estimate.features import photo_features

    net = model.depth_net
    device = next(net.parameters()).device
    d = torch.as_tensor(depths, dtype=torch.float32, device=device)
    k = torch.as_tensor(np.broadcast_to(K, (len(depths), 3, 3)).copy(), dtype=torch.float32,
                        device=device)
    out = net(encode_depth(d, k))
    stride = depths.shape[1] // out["prob"].shape[1]
    half = stride // 2
    descs, xyzs, views, scores, globals_ = [], [], [], [], []
    for v in range(len(depths)):
        cell_depth = depths[v, half::stride, half::stride][: out["prob"].shape[1],
                                                           : out["prob"].shape[2]]
        on_object = cell_depth > 0
        prob = out["prob"][v].cpu().numpy()
        globals_.append(photo_features(model, depths[v], K, bbox_of_mask(depths[v] > 0),
                                       EstimateConfig()).global_descriptor)
        rows, cols = np.nonzero(on_object)
        if len(rows) == 0:
            continue
        order = np.argsort(-prob[rows, cols])[:keypoints]
        rows, cols = rows[order], cols[order]
        # 3D point of each cell: its centre pixel's depth, back-projected into the object frame.
        pix_r, pix_c = rows * stride + half, cols * stride + half
        xyzs.append(backproject_pixels(pix_r, pix_c, depths[v, pix_r, pix_c], K, poses[v]))
        descs.append(out["desc"][v][:, torch.as_tensor(rows), torch.as_tensor(cols)].T
                     .cpu().numpy())
        views.append(np.full(len(rows), v))
        scores.append(prob[rows, cols])
    return (np.concatenate(descs), np.concatenate(xyzs), np.concatenate(views),
            np.concatenate(scores), np.stack(globals_))


def _outline_mesh(cad_dir: Path, entry: CacheEntry, max_faces: int):
    """The object's mesh for fits, edges and overlays: welded (faces that meet share their
    vertices, so that only true borders read as contours) and at most max_faces, decimated
    by quadric error, which keeps the surface closed (a subset of faces would leave holes
    whose borders read as contours). Empty (with a warning) where the CAD file cannot be
    read."""
    from rgb2cad.pipeline.meshes import MeshError, decimate, load_mesh, weld

    try:
        mesh = load_mesh(cad_dir / entry.mesh_path)
    except (MeshError, OSError) as exc:
        log.warning("%s: no outline mesh for overlays (%s)", entry.object_id, exc)
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    vertices, faces = decimate(*weld(mesh.vertices, mesh.faces), max_faces)
    used, inverse = np.unique(faces, return_inverse=True)
    return vertices[used], inverse.reshape(-1, 3)


def _export_object(model: LoadedModel, entry: CacheEntry, cad_dir: Path, config: ExportConfig,
                   out_path: Path, file_attrs: dict) -> None:
    """One object's repository, written as a part of the repository at out_path."""
    with Shard(entry.shard_path) as shard:
        poses = shard.array("cam_from_obj")
        views = pick_views(poses, shard.array("distance"), config.views)
        depths = np.stack([shard.depth(int(v)) for v in views])
        K, size = shard.K, object_size(shard)
        up_axis = shard.config.get("up_axis", "z")
    desc, xyz, view, score, global_ = describe_depth_views(
        model, depths, K, poses[views], config.keypoints)
    verts, faces = _outline_mesh(cad_dir, entry, config.outline_faces)
    # As the repository stores them, so that what is derived here is what a reader derives.
    repo = ObjectRepository(entry.object_id, desc, xyz, view, score, poses[views], K,
                            global_, verts.astype(np.float32), faces.astype(np.int32), size,
                            up_axis)
    if config.derive:
        repo.derived = derive(repo, EstimateConfig())
    write_object(out_path, repo, file_attrs)


@dataclass
class ExportSummary:
    exported: list[str] = field(default_factory=list)  # object ids written now
    skipped: list[str] = field(default_factory=list)  # object ids already complete there
    failed: dict[str, str] = field(default_factory=dict)  # object id -> reason

    @property
    def ok(self) -> bool:
        return not self.failed


def export_repository(cache_dir: Path, run_dir: Path, out_path: Path,
                      object_ids: list[str] | None = None,
                      config: ExportConfig = ExportConfig(), force: bool = False,
                      progress: bool = True, device: str = "cpu",
                      shard: Share | None = None,
                      on_object: Callable[[str], None] | None = None) -> ExportSummary:
    """Write (or complete) the repository at out_path with the model of run_dir, from the
    render cache at cache_dir; one object's failure never loses the others. With `shard`,
    only that share of the objects (by id and mesh size, the split of `render --shard`):
    N jobs export into one repository (each object a part of its own, merged under a lock)
    or into N, merged with `rgb2cad merge`. `on_object(id)` as each object ends, done or
    failed (progress where the bar is elsewhere: export on Ray)."""
    from tqdm import tqdm

    model = load_model(run_dir, device)
    sha = model_sha256(model)
    out_path = Path(out_path)
    if force and shard is None:
        out_path.unlink(missing_ok=True)
        shutil.rmtree(parts_dir(out_path), ignore_errors=True)
    elif out_path.exists():
        try:
            attrs = read_attrs(out_path)
        except (OSError, ValueError) as exc:
            raise ExportError(f"{exc}; or give another --out") from None
        if attrs.get("model_sha256") not in (None, sha):
            raise ExportError(f"{out_path}: was exported with another model "
                              f"({attrs.get('model_path')}); use another --out or --force")
    for part in parts_dir(out_path).glob("*.h5"):  # a killed export's, of another model
        if read_attrs(part).get("model_sha256") != sha:
            log.warning("%s: a part exported with another model; removed", part)
            part.unlink()
    entries = {e.object_id: e for e in read_render_index(cache_dir)}
    cad_dir = Path(json.loads((Path(cache_dir) / "index.json").read_text())["cad_dir"])
    summary = ExportSummary()
    wanted = object_ids or sorted(entries)
    if shard is not None:
        mine = select_share({o: file_cost(cad_dir / e.mesh_path) for o, e in entries.items()},
                            shard)
        wanted = [o for o in wanted if o in mine or o not in entries]
    for oid in wanted:
        if oid not in entries:
            summary.failed[oid] = (f"unknown object id {oid!r}: not in {cache_dir}/index.json")
            log.error("%s", summary.failed[oid])
    done = set() if force else set(list_objects(out_path))
    todo = [o for o in wanted if o in entries and o not in done]
    summary.skipped = [o for o in wanted if o in done]
    file_attrs = {"model_path": str(model.path), "model_sha256": sha,
                  "train_config": json.dumps(model.train_config),
                  "export_config": json.dumps(dataclasses.asdict(config)),
                  "rgb_branch": model.rgb_branch, "cache_dir": str(Path(cache_dir).resolve())}
    out_path.parent.mkdir(parents=True, exist_ok=True)
    for oid in tqdm(todo, unit="object", disable=not progress, dynamic_ncols=True):
        entry = entries[oid]
        try:
            _export_object(model, entry, cad_dir, config, out_path, file_attrs)
            summary.exported.append(oid)
        except (OSError, ValueError) as exc:  # a full disk, a damaged or foreign shard: the
            # message names the file
            summary.failed[oid] = str(exc)
            log.error("%s: %s", oid, summary.failed[oid])
        except Exception as exc:  # one object's failure never loses the rest of the batch
            summary.failed[oid] = f"{entry.shard_path}: {type(exc).__name__}: {exc}"
            log.error("%s: %s", oid, summary.failed[oid])
        if on_object is not None:
            on_object(oid)
    try:
        merge_parts(out_path, lambda holder: log.warning(
            "%s: %s is merging into this repository; waiting for it", out_path, holder))
    except OSError as exc:
        raise ExportError(str(exc)) from None
    if shard is None:  # a share's export leaves it to the merge of all shares
        index_catalogue(out_path)
    return summary


def index_catalogue(out_path: Path) -> None:
    """The catalogue index of a repository of CatalogueConfig.index_from objects or more,
    built now rather than at the first photo of every estimate process."""
    from rgb2cad.pipeline.estimate.shortlist import catalogue_index

    if Path(out_path).is_file():
        catalogue_index(out_path)
