"""Training quadruplets read lazily from the render cache (and real RGB-D pairs).

A sample is (A, B) two depth renders of one object whose rotations differ by pi/12..pi/3, and
(C, D) an aligned depth + RGB pair drawn independently. Shards are opened on first use in each
data-loader worker; nothing is loaded up front, so a cache of any size trains in bounded memory.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from rgb2cad.cache.render_index import PAIRS_FOLDER, read_pairs_index, read_render_index
from rgb2cad.cache.shards import DEPTH, RGBD, Shard, ShardKind, check_shard
from rgb2cad.geometry.crop import scale_crop_matrix, warp
from rgb2cad.geometry.viewpoint import geodesic_distances
from rgb2cad.model.augment import inplane_zoom, jitter_colour, random_scale_crop, sensor_noise


class DataError(ValueError):
    """Training data that cannot be used; the message names the path and the fix."""


@dataclass(frozen=True)
class PairRange:
    min_angle: float = np.pi / 12
    max_angle: float = np.pi / 3
    # Augmentation of A and B: the grid's views all have in-plane rotation 0 and three
    # distances; photos do not. Each view is turned about its optical axis and zoomed.
    inplane: float = np.pi / 6
    zoom: tuple[float, float] = (0.85, 1.2)
    # Cross-view transfer: A lies within this angle of the posed colour view C/D, about the
    # gap between a photo and its nearest repository views.
    cross_max_angle: float = np.pi / 4


def object_size(shard: Shard) -> float:
    """Bounding-box diagonal of a depth shard's mesh, from its distances and render config."""
    config = shard.config
    d_fit = float(shard.array("distance").min()) / min(config["distance_factors"])
    return 2.0 * d_fit * float(np.sin(np.radians(config["fov_deg"]) / 2.0))


def resize_to(size: int, height: int, width: int) -> np.ndarray:
    """Pixel map (3, 3) of a centred square crop of (height, width) resized to size."""
    side = min(height, width)
    return scale_crop_matrix((width - side) / 2, (height - side) / 2, side, size)


class _ShardPool:
    """Open shards per process, opened on first use (h5py handles do not survive fork)."""

    def __init__(self):
        self._open: dict[Path, Shard] = {}

    def get(self, path: Path) -> Shard:
        shard = self._open.get(path)
        if shard is None:
            if len(self._open) > 64:
                for s in self._open.values():
                    s.close()
                self._open.clear()
            shard = self._open[path] = Shard(path)
        return shard


class RGBDSource:
    """Aligned depth + RGB pairs: `get(index, rng)` -> (depth (H,W), K (3,3), rgb (H,W,3))."""

    def __len__(self) -> int:
        raise NotImplementedError

    def get(self, index: int, rng: np.random.Generator, pool: _ShardPool):
        raise NotImplementedError

    real_depth = False  # True: A and B get sensor noise to look like C


def check_shards(paths: list[Path], kind: ShardKind) -> None:
    """DataError naming the first damaged, foreign or missing shard and the fix: found here,
    before training starts, not in a data-loader process mid-run."""
    for path in paths:
        problem = check_shard(path, kind)
        if problem is not None:
            raise DataError(f"{path}: {problem}; run `rgb2cad render` again to rebuild it")


class ShardRGBD(RGBDSource):
    """Pairs stored in rgbd or pairs shards (one K per shard, or one per view); each view
    carries its cam_from_obj."""

    def __init__(self, paths: list[Path]):
        self.items = []
        self.by_path: dict[Path, list[int]] = {}  # a shard's item indices
        poses = []
        for path in paths:
            with Shard(path) as shard:
                first = len(self.items)
                self.items += [(path, i) for i in range(shard.num_views)]
                self.by_path[path] = list(range(first, len(self.items)))
                poses.append(shard.array("cam_from_obj"))
        # Read once here, not per sample: the cross-view sampling asks for a pose every item.
        self.poses = np.concatenate(poses) if poses else np.zeros((0, 4, 4))

    def __len__(self) -> int:
        return len(self.items)

    def get(self, index, rng, pool):
        path, view = self.items[index]
        shard = pool.get(path)
        K = shard.K
        return shard.depth(view), (K[view] if K.ndim == 3 else K), shard.rgb(view)

    def pose(self, index: int) -> np.ndarray:
        """cam_from_obj (4, 4) of item `index`."""
        return self.poses[index]


class SyntheticRGBD(ShardRGBD):
    """The render cache's colour views (`rgb2cad render --rgbd-views N`)."""

    def __init__(self, cache_dir: Path):
        paths = [e.rgbd_path for e in read_render_index(cache_dir) if e.rgbd_path is not None]
        check_shards(paths, RGBD)
        super().__init__(paths)
        if not self.items:
            raise DataError(f"{cache_dir}: the cache has no RGB-D pairs; render them with "
                            "`rgb2cad render --rgbd-views 50` or train with --rgbd folder:DIR")


class FolderRGBD(RGBDSource):
    """Real aligned pairs: DIR/rgb/*.png (or .jpg), DIR/depth/*.png (uint16, same names) and
    DIR/camera.json with `cam_K` (9 numbers, row-major) or `K` (3x3) and `depth_scale`."""

    real_depth = True

    def __init__(self, folder: Path):
        folder = Path(folder)
        camera = folder / "camera.json"
        if not camera.is_file():
            raise DataError(f"{camera}: missing; give the intrinsics as "
                            '{"cam_K": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "depth_scale": 1.0}')
        info = json.loads(camera.read_text())
        K = info.get("cam_K", info.get("K"))
        if K is None:
            raise DataError(f"{camera}: no cam_K; add the 3x3 intrinsics, row-major")
        self.K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self.depth_scale = float(info.get("depth_scale", 1.0))
        rgb = sorted([*folder.glob("rgb/*.png"), *folder.glob("rgb/*.jpg")])
        self.pairs = [(p, folder / "depth" / f"{p.stem}.png") for p in rgb]
        self.pairs = [(r, d) for r, d in self.pairs if d.is_file()]
        if not self.pairs:
            raise DataError(f"{folder}: no rgb/NAME.png with depth/NAME.png pairs")

    def __len__(self) -> int:
        return len(self.pairs)

    def get(self, index, rng, pool):
        rgb_path, depth_path = self.pairs[index]
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if bgr is None or depth is None:
            raise DataError(f"{rgb_path}: unreadable image or depth; remove the pair")
        return depth.astype(np.float32) * self.depth_scale, self.K, bgr[..., ::-1].copy()


def rgbd_source(spec: str, cache_dir: Path) -> RGBDSource:
    """`synthetic`, `folder:DIR` or `pix3d:DIR` (see docs/method.md)."""
    kind, _, arg = spec.partition(":")
    if kind == "synthetic":
        return SyntheticRGBD(cache_dir)
    if kind == "folder":
        return FolderRGBD(Path(arg))
    if kind == "pix3d":
        shards = read_pairs_index(Path(cache_dir) / PAIRS_FOLDER, Path(arg))
        if not shards:
            raise DataError(f"{arg}: no Pix3D pairs in {Path(cache_dir) / PAIRS_FOLDER}; run "
                            f"`rgb2cad render --pix3d-pairs {arg} --out {cache_dir}` first")
        return ShardRGBD(shards)
    raise DataError(f"--rgbd {spec!r}: expected synthetic, folder:DIR or pix3d:DIR")


def catalogue_entries(cache_dir: Path) -> list:
    """The render cache's index entries; DataError where it holds no object."""
    entries = read_render_index(cache_dir)
    if not entries:
        raise DataError(f"{cache_dir}: the render cache has no objects; "
                        "run `rgb2cad render` first")
    return entries


def catalogue_size(cache_dir: Path) -> int:
    """How many objects the render cache at `cache_dir` holds."""
    return len(catalogue_entries(cache_dir))


class QuadrupletDataset(torch.utils.data.Dataset):
    """Item i is a quadruplet drawn with a generator seeded by (seed, i): reproducible, and a
    resumed run continues the same sequence.

    Returns a dict of arrays, for an input size S:
        depth_a, depth_b, depth_c: (S, S) float32 z-depth; K_a, K_b, K_c: (3, 3)
        pose_a, pose_b: (4, 4) cam_from_obj; size: () object diagonal, CAD units
        rgb_d: (S, S, 3) uint8, pixel-aligned with depth_c
        cross: () bool, and pose_c (4, 4): with cross_view, C/D is a colour view of A's object
            with known pose, A within cross_max_angle of it (identity and False otherwise)
    """

    def __init__(self, cache_dir: Path, size: int, length: int, seed: int = 0,
                 rgbd: RGBDSource | None = None, pairs: PairRange = PairRange(),
                 augment: bool = True, cross_view: bool = False):
        self.entries = catalogue_entries(cache_dir)
        check_shards([e.shard_path for e in self.entries], DEPTH)
        self.size, self.length, self.seed = size, length, seed
        self.rgbd, self.pairs, self.augment = rgbd, pairs, augment
        self.cross_view = cross_view and isinstance(rgbd, SyntheticRGBD)
        self._pool = _ShardPool()
        self._poses_size: dict[Path, tuple[np.ndarray, float]] = {}  # read once per shard

    def __len__(self) -> int:
        return self.length

    def _view(self, shard: Shard, view: int, pose: np.ndarray, rng: np.random.Generator):
        """One grid view at the input size, turned and zoomed when augmenting:
        (depth (S, S), K (3, 3), cam_from_obj (4, 4))."""
        depth, K = shard.depth(view), shard.K
        new_from_old = resize_to(self.size, *depth.shape)
        K = new_from_old @ K
        if self.augment:
            turn, K, cam_new_from_old = inplane_zoom(
                K, rng.uniform(-self.pairs.inplane, self.pairs.inplane),
                rng.uniform(*self.pairs.zoom))
            new_from_old = turn @ new_from_old
            pose = cam_new_from_old @ pose
        return warp(depth, new_from_old, self.size, nearest=True), K, pose

    def __getitem__(self, index: int) -> dict:
        rng = np.random.default_rng([self.seed, index])
        entry = self.entries[rng.integers(len(self.entries))]
        shard = self._pool.get(entry.shard_path)
        if entry.shard_path not in self._poses_size:
            self._poses_size[entry.shard_path] = (shard.array("cam_from_obj"),
                                                  object_size(shard))
        poses, size = self._poses_size[entry.shard_path]
        colour = None
        if self.cross_view and self.rgbd.by_path.get(entry.rgbd_path):
            colour = int(rng.choice(self.rgbd.by_path[entry.rgbd_path]))
            pose_c = self.rgbd.pose(colour)
            near = np.flatnonzero(geodesic_distances(pose_c[:3, :3], poses[:, :3, :3])
                                  <= self.pairs.cross_max_angle)
        for _ in range(20):
            if colour is not None and len(near):
                a = int(rng.choice(near))
            else:
                a = int(rng.integers(len(poses)))
            angles = geodesic_distances(poses[a, :3, :3], poses[:, :3, :3])
            choices = np.flatnonzero((angles >= self.pairs.min_angle)
                                     & (angles <= self.pairs.max_angle))
            if len(choices):
                break
        else:
            raise DataError(f"{entry.shard_path}: no two views differ by "
                            f"{np.degrees(self.pairs.min_angle):.0f}-"
                            f"{np.degrees(self.pairs.max_angle):.0f} degrees; "
                            "render a finer grid (--az-step, --el-step)")
        b = int(rng.choice(choices))
        depth_a, K_a, pose_a = self._view(shard, a, poses[a], rng)
        depth_b, K_b, pose_b = self._view(shard, b, poses[b], rng)
        sample = {"depth_a": depth_a, "K_a": K_a, "pose_a": pose_a, "depth_b": depth_b,
                  "K_b": K_b, "pose_b": pose_b, "size": np.float64(size),
                  "index": np.int64(index)}  # seeds the sample's own random stream in training
        if self.rgbd is not None:
            cross = colour is not None and len(near) > 0
            if colour is None:
                colour = int(rng.integers(len(self.rgbd)))
            depth_c, K_c, rgb_d = self.rgbd.get(colour, rng, self._pool)
            sample["cross"] = np.bool_(cross)
            sample["pose_c"] = pose_c if cross else np.eye(4)
            h, w = depth_c.shape
            new_from_old = (random_scale_crop(rng, h, w, self.size) if self.augment
                            else resize_to(self.size, h, w))
            sample["depth_c"] = warp(depth_c, new_from_old, self.size, nearest=True)
            sample["K_c"] = new_from_old @ K_c
            rgb = warp(rgb_d, new_from_old, self.size, nearest=False)
            sample["rgb_d"] = jitter_colour(rgb, rng) if self.augment else rgb
            if self.rgbd.real_depth:
                sample["depth_a"] = sensor_noise(depth_a, rng)
                sample["depth_b"] = sensor_noise(depth_b, rng)
        return {k: torch.as_tensor(np.ascontiguousarray(v)) for k, v in sample.items()}
