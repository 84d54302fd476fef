"""Annotated test data: BOP-format and Pix3D-format data sets as object instances.

Every instance carries its image path, intrinsics, ground-truth cam_from_obj (OpenCV camera,
the CAD file's frame and units) and the object's box.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from rgb2cad.geometry.camera import project, transform_points
from rgb2cad.geometry.crop import bbox_of_mask
from rgb2cad.geometry.metrics import symmetry_rotations
from rgb2cad.images import InputError, image_size, read_image

log = logging.getLogger(__name__)

# Pix3D's camera looks along +z with +y up and +x left; OpenCV's has x right, y down.
CV_FROM_PIX3D = np.diag([-1.0, -1.0, 1.0, 1.0])
PIX3D_SENSOR_MM = 32.0


class DatasetError(ValueError):
    """A data set that cannot be read; the message names the file and the fix."""


@dataclass
class Instance:
    image: Path | None  # colour image (None for depth-only data)
    object_id: str  # the repository's id (BOP: obj_000002; Pix3D: the model path)
    K: np.ndarray  # (3, 3)
    cam_from_obj: np.ndarray  # (4, 4) ground truth
    bbox: tuple[float, float, float, float]  # x0, y0, x1, y1 in pixels
    key: dict = field(default_factory=dict)  # e.g. BOP scene_id, im_id, obj_id
    mask: Path | None = None
    depth: Path | None = None  # uint16 PNG, depth = value x depth_scale (CAD units)
    depth_scale: float = 1.0
    # (S, 3, 3) rotations under which the model looks the same (BOP's models_info.json;
    # geometry.metrics.symmetry_rotations); None where the data set names none.
    symmetries: np.ndarray | None = None

    def read(self, modality: str) -> np.ndarray:
        """The colour image (H, W, 3) uint8 or the depth map (H, W) float32 in CAD units."""
        if modality == "rgb":
            if self.image is None:
                raise InputError(f"instance of {self.object_id} has no colour image")
            return read_image(self.image)
        if self.depth is None:
            raise InputError(f"{self.image}: no depth image; evaluate with --modality rgb")
        depth = cv2.imread(str(self.depth), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise InputError(f"{self.depth}: unreadable depth image")
        return depth.astype(np.float32) * self.depth_scale


def bbox_of_projection(vertices: np.ndarray, K: np.ndarray, cam_from_obj: np.ndarray,
                       width: int, height: int) -> tuple[float, float, float, float] | None:
    front = transform_points(cam_from_obj, vertices)[:, 2] > 0
    if not front.any():
        return None
    uv = project(K, cam_from_obj, vertices[front])
    x0, y0 = np.clip(uv.min(axis=0), 0, [width - 1, height - 1])
    x1, y1 = np.clip(uv.max(axis=0), 0, [width - 1, height - 1])
    return (float(x0), float(y0), float(x1), float(y1)) if x1 > x0 and y1 > y0 else None


def read_json(path: Path, what: str = ""):
    """A data set's JSON file; DatasetError naming it where it is missing or not JSON (and
    `what` it should hold, where given)."""
    expected = f"; expected {what}" if what else ""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing{f' ({what})' if what else ''}") from None
    except ValueError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc}){expected}") from None


def load_bop(root: Path, split: str = "test") -> tuple[list[Instance], Path]:
    """Instances of a BOP data set (models/, models_info.json, <split>/<scene>/...) and the
    folder of its CAD models. Boxes come from the visible masks where present, else from
    scene_gt_info.json, else from the projected model."""
    root = Path(root)
    models = root / "models"
    split_dir = root / split
    if not models.is_dir() or not split_dir.is_dir():
        raise DatasetError(f"{root}: not a BOP data set (needs models/ and {split}/)")
    instances: list[Instance] = []
    vertex_cache: dict[int, np.ndarray] = {}
    symmetries = _bop_symmetries(models / "models_info.json")
    for scene in sorted(p for p in split_dir.iterdir() if p.is_dir()):
        cameras = read_json(scene / "scene_camera.json")
        gts = read_json(scene / "scene_gt.json")
        info_path = scene / "scene_gt_info.json"
        infos = read_json(info_path) if info_path.is_file() else {}
        for im_key, gt_list in sorted(gts.items(), key=lambda kv: int(kv[0])):
            im_id = int(im_key)
            image = next((p for p in (scene / "rgb" / f"{im_id:06d}.png",
                                      scene / "rgb" / f"{im_id:06d}.jpg") if p.is_file()), None)
            if image is None:
                log.warning("%s: no rgb/%06d.png or .jpg; skipped", scene, im_id)
                continue
            cam = cameras.get(im_key)
            if cam is None or "cam_K" not in cam:
                raise DatasetError(f"{scene / 'scene_camera.json'}: image {im_key} has no cam_K")
            K = np.asarray(cam["cam_K"], dtype=np.float64).reshape(3, 3)
            depth = scene / "depth" / f"{im_id:06d}.png"
            for idx, gt in enumerate(gt_list):
                pose = np.eye(4)
                pose[:3, :3] = np.asarray(gt["cam_R_m2c"], dtype=np.float64).reshape(3, 3)
                pose[:3, 3] = np.asarray(gt["cam_t_m2c"], dtype=np.float64)
                obj_id = int(gt["obj_id"])
                mask_path = scene / "mask_visib" / f"{im_id:06d}_{idx:06d}.png"
                bbox = None
                if mask_path.is_file():
                    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
                    bbox = bbox_of_mask(mask > 0) if mask is not None else None
                info = infos.get(im_key, [{}] * len(gt_list))[idx] if infos else {}
                if bbox is None and info.get("bbox_visib", [-1])[0] >= 0 and "bbox_visib" in info:
                    x, y, w, h = info["bbox_visib"]
                    bbox = (float(x), float(y), float(x + w - 1), float(y + h - 1))
                if bbox is None:
                    if obj_id not in vertex_cache:
                        from rgb2cad.pipeline.meshes import load_mesh

                        vertex_cache[obj_id] = load_mesh(models / f"obj_{obj_id:06d}.ply").vertices
                    height, width = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE).shape
                    bbox = bbox_of_projection(vertex_cache[obj_id], K, pose, width, height)
                if bbox is None:
                    log.warning("%s image %d object %d: not in view; skipped", scene, im_id,
                                obj_id)
                    continue
                key = {"scene_id": int(scene.name), "im_id": im_id, "obj_id": obj_id}
                if "visib_fract" in info:
                    key["visib_fract"] = float(info["visib_fract"])
                instances.append(Instance(image, f"obj_{obj_id:06d}", K, pose, bbox, key,
                                          mask_path if mask_path.is_file() else None,
                                          depth if depth.is_file() else None,
                                          float(cam.get("depth_scale", 1.0)),
                                          symmetries.get(obj_id)))
    return instances, models


def _bop_symmetries(path: Path) -> dict[int, np.ndarray]:
    """obj_id -> its symmetry rotations (S, 3, 3) from models_info.json, for the objects
    that have any; {} without the file."""
    if not path.is_file():
        return {}
    found = {}
    for obj_id, info in read_json(path).items():
        discrete, continuous = info.get("symmetries_discrete"), info.get("symmetries_continuous")
        if discrete or continuous:
            found[int(obj_id)] = symmetry_rotations(discrete, continuous)
    return found


def select_instances(instances: list[Instance], min_visib: float = 0.0,
                     every: int = 1) -> list[Instance]:
    """The instances at least min_visib visible (BOP's visib_fract; instances without one
    are kept) in every `every`-th image (images in the order they first appear)."""
    images: dict = {}
    for inst in instances:
        images.setdefault(inst.image, len(images))
    return [i for i in instances if images[i.image] % every == 0
            and i.key.get("visib_fract", 1.0) >= min_visib]


def pix3d_K(focal_length_mm: float, width: int, height: int) -> np.ndarray:
    """Pix3D intrinsics: f_px = focal_length * W / 32 for both axes, principal point at the
    image centre; (W - 1) / 2 in OpenCV pixel coordinates."""
    f = focal_length_mm * width / PIX3D_SENSOR_MM
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def pix3d_cam_from_obj(rot_mat, trans_mat) -> np.ndarray:
    """OpenCV cam_from_obj of a Pix3D annotation: diag(-1, -1, 1, 1) @ [rot_mat | trans_mat]."""
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(rot_mat, dtype=np.float64)
    pose[:3, 3] = np.asarray(trans_mat, dtype=np.float64)
    return CV_FROM_PIX3D @ pose


def pix3d_object_id(model: str) -> str:
    """The render cache's id of a Pix3D model path: 'model/bed/IKEA_X/model.obj' rendered with
    --cad-dir PIX3D/model gives 'bed/IKEA_X/model'."""
    path = Path(model)
    parts = path.with_suffix("").parts
    return "/".join(parts[1:] if parts and parts[0] == "model" else parts)


def load_pix3d(root: Path, categories: list[str] | None = None,
               clean_only: bool = True) -> tuple[list[Instance], Path]:
    """Instances of Pix3D (pix3d.json beside img/, mask/, model/) and the CAD folder model/.
    With clean_only, as in the paper's protocol: untruncated, unoccluded images only."""
    root = Path(root)
    entries = read_json(root / "pix3d.json")
    instances = []
    for e in entries:
        if categories and e.get("category") not in categories:
            continue
        if clean_only and (e.get("truncated") or e.get("occluded")
                           or e.get("slightly_occluded")):
            continue
        try:
            width, height = (int(v) for v in e["img_size"])
            K = pix3d_K(float(e["focal_length"]), width, height)
            pose = pix3d_cam_from_obj(e["rot_mat"], e["trans_mat"])
            x0, y0, x1, y1 = (float(v) for v in e["bbox"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{root / 'pix3d.json'}: entry {e.get('img')!r} lacks or has a "
                               f"bad field ({exc})") from None
        instances.append(Instance(root / e["img"], pix3d_object_id(e["model"]), K, pose,
                                  (x0, y0, x1, y1), {"img": e["img"],
                                                     "category": e.get("category", "")},
                                  root / e["mask"] if e.get("mask") else None))
    return instances, root / "model"


def outside_fractions(instances: list[Instance], models: Path) -> list[float | None]:
    """Per instance (in order), the share of its object's silhouette at the annotated pose
    that lies outside the photo (geometry.silhouette.outside_fraction: what truncation the
    annotation implies, which Pix3D's flags leave unknown); None where its object has no
    CAD file in `models` or it has no colour image."""
    from rgb2cad.geometry.silhouette import outside_fraction
    from rgb2cad.pipeline.meshes import find_cad_files, load_mesh

    files = {f.object_id: f.path for f in find_cad_files(models)}
    meshes, out = {}, []
    for i in instances:
        if i.object_id not in files or i.image is None:
            out.append(None)
            continue
        if i.object_id not in meshes:
            meshes[i.object_id] = load_mesh(files[i.object_id])
        mesh = meshes[i.object_id]
        width, height = image_size(i.image)
        out.append(outside_fraction(mesh.vertices, mesh.faces, i.K, i.cam_from_obj, height,
                                    width))
    return out


def select_untruncated(instances: list[Instance], models: Path,
                       max_outside: float) -> list[Instance]:
    """The instances whose object's silhouette lies at most max_outside outside the photo
    (outside_fractions), each with its share in key["outside_frac"]; those whose object has
    no CAD file in `models` are dropped."""
    kept = []
    for i, outside in zip(instances, outside_fractions(instances, models), strict=True):
        if outside is not None and outside <= max_outside:
            i.key["outside_frac"] = round(outside, 4)
            kept.append(i)
    return kept


VIEWS_NAME = "views.json"


def write_views_dataset(cache_dir: Path, out_dir: Path, kind: str = "rgbd",
                        views: dict[str, list[int]] | None = None) -> Path:
    """Write views of a render cache as a `views:DIR` data set (docs/formats.md): PNG images
    (colour for rgbd shards), uint16 depth PNGs and out_dir/views.json with known poses and
    boxes from the object's visible pixels. `kind` "depth" writes grid views (depth only);
    `views` picks view indices per object (default all)."""
    from rgb2cad.cache.atomic import write_text_atomic
    from rgb2cad.cache.render_index import read_render_index
    from rgb2cad.cache.shards import Shard

    out_dir = Path(out_dir)
    for sub in ("rgb", "depth"):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    records = []
    for entry in read_render_index(cache_dir):
        path = entry.rgbd_path if kind == "rgbd" else entry.shard_path
        if path is None:
            continue
        with Shard(path) as shard:
            poses = shard.array("cam_from_obj")
            depth_scale = float(shard.depth(0).max()) / 60000.0 or 1.0
            for v in (views or {}).get(entry.object_id, range(shard.num_views)):
                depth = shard.depth(v)
                bbox = bbox_of_mask(depth > 0)
                if bbox is None:
                    continue  # hidden by clutter
                stem = f"{entry.object_id.replace('/', '__')}_{kind}_{v:04d}"
                record = {"object_id": entry.object_id, "cam_K": shard.K.ravel().tolist(),
                          "cam_from_obj": poses[v].tolist(), "bbox": list(bbox),
                          "depth": f"depth/{stem}.png", "depth_scale": depth_scale}
                cv2.imwrite(str(out_dir / record["depth"]),
                            np.round(depth / depth_scale).astype(np.uint16))
                if kind == "rgbd":
                    record["image"] = f"rgb/{stem}.png"
                    cv2.imwrite(str(out_dir / record["image"]), shard.rgb(v)[..., ::-1])
                records.append(record)
    write_text_atomic(out_dir / VIEWS_NAME, json.dumps(records, indent=1) + "\n")
    return out_dir


def load_views(root: Path) -> list[Instance]:
    """Instances of a `views:DIR` data set: DIR/views.json, a list of {image and/or depth
    (paths relative to DIR), depth_scale, object_id, cam_K (9 numbers), cam_from_obj (4x4),
    bbox [x0, y0, x1, y1]}."""
    root = Path(root)
    instances = []
    for i, r in enumerate(read_json(root / VIEWS_NAME)):
        try:
            instances.append(Instance(root / r["image"] if r.get("image") else None,
                                      str(r["object_id"]),
                                      np.asarray(r["cam_K"], dtype=np.float64).reshape(3, 3),
                                      np.asarray(r["cam_from_obj"], dtype=np.float64),
                                      tuple(float(v) for v in r["bbox"]), {"index": i},
                                      depth=root / r["depth"] if r.get("depth") else None,
                                      depth_scale=float(r.get("depth_scale", 1.0))))
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetError(f"{root / VIEWS_NAME}: entry {i} lacks or has a bad field "
                               f"({exc})") from None
    return instances


def load_dataset(spec: str) -> tuple[list[Instance], Path | None]:
    """`bop:DIR`, `pix3d:DIR` or `views:DIR` to (instances, the folder of its CAD models)."""
    kind, _, arg = spec.partition(":")
    if kind == "bop" and arg:
        return load_bop(Path(arg))
    if kind == "pix3d" and arg:
        return load_pix3d(Path(arg))
    if kind == "views" and arg:
        return load_views(Path(arg)), None
    raise DatasetError(f"--dataset {spec!r}: expected bop:DIR, pix3d:DIR or views:DIR")
