"""Pix3D training pairs: each photo cropped around its object, with the CAD model's depth
rendered at the annotated pose through the same crop (the paper's protocol for branches C, D).

Only the pixel alignment of photo and depth is used in training; the pose annotation serves
to render the depth. Pairs are content-addressed shards (`pairs` kind, docs/formats.md) under
CACHE/pix3d_pairs/, rendered by `rgb2cad render --pix3d-pairs DIR`; their index.json tells
training (`--rgbd pix3d:DIR`) which shards belong to which Pix3D folder.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np

from rgb2cad.cache.render_index import write_pairs_index
from rgb2cad.cache.shards import PAIRS, cache_key, check_shard
from rgb2cad.geometry.crop import crop_matrix, warp
from rgb2cad.images import read_image
from rgb2cad.pipeline.datasets import Instance, load_pix3d
from rgb2cad.pipeline.meshes import MeshError, file_sha256, load_mesh
from rgb2cad.pipeline.render.jobs import ObjectJob, RenderError, pairs_plan, render_object

log = logging.getLogger(__name__)


def render_pix3d_pairs(root: Path, out_dir: Path, size: int = 224, margin: float = 1.4,
                       progress: bool = True) -> list[Path]:
    """Render (or find) the pairs shards of every Pix3D model of the folder `root` into
    out_dir and record them in its index; returns their paths."""
    from tqdm import tqdm

    root, out_dir = Path(root), Path(out_dir)
    instances, model_dir = load_pix3d(root, clean_only=False)
    by_model: dict[str, list[Instance]] = {}
    for inst in instances:
        by_model.setdefault(inst.object_id, []).append(inst)
    out_dir.mkdir(parents=True, exist_ok=True)
    shards = []
    for object_id, group in tqdm(sorted(by_model.items()), unit="model", disable=not progress):
        mesh_path = next((p for p in model_dir.glob(f"{object_id}.*")
                          if p.suffix.lower() == ".obj"), None)
        if mesh_path is None:
            log.error("%s: no model/%s.obj; its %d photos skipped", root, object_id, len(group))
            continue
        sha = file_sha256(mesh_path)
        annotations = [(str(i.image.relative_to(root)), i.cam_from_obj.round(6).tolist(),
                        list(i.bbox)) for i in group]
        config_json = json.dumps({"size": size, "margin": margin, "annotations": hashlib.sha256(
            json.dumps(annotations).encode()).hexdigest()}, sort_keys=True)
        key = cache_key(sha, config_json, PAIRS)
        shard = out_dir / f"{key}.h5"
        shards.append(shard)
        if check_shard(shard, PAIRS, key) is None:
            continue
        Ks, poses, crops = [], [], []
        for inst in group:
            try:
                rgb = read_image(inst.image)
            except ValueError as exc:
                log.error("%s", exc)
                continue
            crop_from_image = crop_matrix(rgb.shape[1], rgb.shape[0], inst.bbox, size, margin)
            crops.append(warp(rgb, crop_from_image, size, nearest=False))
            Ks.append(crop_from_image @ inst.K)
            poses.append(inst.cam_from_obj)
        if not crops:
            shards.pop()
            continue
        try:
            mesh = load_mesh(mesh_path)
            job = ObjectJob(object_id, str(mesh_path.relative_to(model_dir)), sha, shard,
                            out_dir / "work" / f"{key}-{os.getpid()}")
            render_object(job, mesh, pairs_plan(config_json, size, np.stack(Ks),
                                                 np.stack(poses), crops),
                          threads=os.cpu_count() or 1, timeout_s=120 + 2.0 * len(crops))
        except (MeshError, RenderError) as exc:
            log.error("%s: %s", mesh_path, exc)
            shards.pop()
    write_pairs_index(out_dir, root, shards)
    return shards
