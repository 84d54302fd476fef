"""The numpy depth rasteriser against known answers and against Blender's own depth."""

import numpy as np

from rgb2cad.geometry.depth_raster import depth_map

K = np.array([[100.0, 0, 50.0], [0, 100.0, 50.0], [0, 0, 1]])


def _square(half: float, z: float, tilt: float = 0.0):
    """A square of side 2*half at depth z, its depth rising by `tilt` per unit of x."""
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    v[:, 2] = z + tilt * v[:, 0]
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_a_square_facing_the_camera_covers_the_pixel_centres_inside_it():
    # Half side 0.25 at z = 1: u, v in 50 +- 25, pixel centres 25..75 inclusive.
    v, f = _square(0.25, 1.0)
    depth = depth_map(v, f, K, np.eye(4), 101, 101)
    covered = np.flatnonzero(depth[50] > 0)
    assert covered[0] == 25 and covered[-1] == 75
    assert np.allclose(depth[depth > 0], 1.0)
    assert (depth[:25] == 0).all() and (depth[76:] == 0).all()


def test_a_tilted_plane_gets_its_exact_depth_at_each_pixel_centre():
    # Plane z = 2 + 0.5 x; along the ray of pixel u, x = (u - 50) / 100 * z, so
    # z = 2 / (1 - 0.5 (u - 50) / 100).
    v, f = _square(0.4, 2.0, tilt=0.5)
    depth = depth_map(v, f, K, np.eye(4), 101, 101)
    u = np.flatnonzero(depth[50] > 0)
    assert np.allclose(depth[50, u], 2.0 / (1 - 0.5 * (u - 50) / 100), rtol=1e-9)


def test_the_nearer_surface_hides_the_farther_one():
    near_v, near_f = _square(0.1, 1.0)
    far_v, far_f = _square(0.3, 2.0)
    v = np.concatenate([far_v, near_v])
    f = np.concatenate([far_f, near_f + 4])
    depth = depth_map(v, f, K, np.eye(4), 101, 101)
    assert depth[50, 50] == 1.0
    assert depth[50, 38] == 2.0  # 50 +- 15 is the far one
    assert depth[0, 0] == 0.0


def test_behind_the_camera_or_no_mesh_is_empty():
    v, f = _square(0.25, -1.0)
    assert depth_map(v, f, K, np.eye(4), 32, 32).sum() == 0
    assert depth_map(v, f[:0], K, np.eye(4), 32, 32).sum() == 0


def test_it_matches_blenders_depth_of_the_same_view(tiny_cache):
    from rgb2cad.cache.render_index import read_render_index
    from rgb2cad.cache.shards import Shard
    from rgb2cad.pipeline.render.builtin_objects import builtin_mesh

    for entry in read_render_index(tiny_cache):
        mesh = builtin_mesh(entry.object_id)
        with Shard(entry.shard_path) as shard:
            poses = shard.array("cam_from_obj")
            for i in range(0, shard.num_views, 5):
                blender = shard.depth(i)
                ours = depth_map(np.asarray(mesh.vertices), np.asarray(mesh.faces), shard.K,
                                 poses[i], *blender.shape)
                both = (blender > 0) & (ours > 0)
                # Blender samples pixel centres too: the masks agree but for a pixel or two
                # on an edge, the depths to float precision.
                assert ((blender > 0) != (ours > 0)).sum() <= 2
                assert np.allclose(ours[both], blender[both], rtol=1e-5)
