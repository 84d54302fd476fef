"""Edge templates: the rotation found on a photo's edges over the whole sphere."""

import numpy as np
import pytest
from drawing import flat_shaded

from rgb2cad.geometry.camera import project
from rgb2cad.geometry.edge_templates import (
    TemplateMatch,
    edge_templates,
    look_along,
    match_templates,
    rotation_onto,
    sphere_directions,
    template_pose,
)
from rgb2cad.geometry.edges import mesh_edges, photo_edge_field
from rgb2cad.geometry.viewpoint import geodesic_distance
from rgb2cad.pipeline.render.builtin_objects import builtin_mesh

K = np.array([[300.0, 0, 127.5], [0, 300.0, 127.5], [0, 0, 1]])


def test_sphere_directions_are_unit_and_evenly_spread():
    d = sphere_directions(400)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    cos = np.clip(d @ d.T - 2 * np.eye(len(d)), -1, 1)
    nearest = np.degrees(np.arccos(cos.max(axis=1)))
    # 400 directions: about 10 degrees apart (4 pi / 400 = 0.0314 sr each).
    assert nearest.min() > 6.0 and nearest.max() < 12.0
    assert np.abs(d.mean(axis=0)).max() < 0.01


@pytest.mark.parametrize("direction", [(0.3, -0.5, 0.8), (0, 0, 1), (0, 0, -1), (1, 0, 0)])
def test_look_along_puts_the_direction_on_the_optical_axis(direction):
    rotation = look_along(np.array(direction, float))
    assert np.allclose(rotation @ rotation.T, np.eye(3)) and np.isclose(np.linalg.det(rotation), 1)
    unit = np.array(direction) / np.linalg.norm(direction)
    assert np.allclose(rotation @ unit, (0, 0, 1))


def test_rotation_onto_takes_the_optical_axis_to_the_ray():
    ray = np.array([0.2, -0.1, 1.0])
    rotation = rotation_onto(ray)
    assert np.allclose(rotation @ (0, 0, 1), ray / np.linalg.norm(ray))
    assert np.allclose(rotation @ rotation.T, np.eye(3))
    assert np.allclose(rotation_onto(np.array([0, 0, 2.0])), np.eye(3))


def _chair():
    mesh = builtin_mesh("chair")
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    size = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    return vertices, faces, centre, size


def test_a_template_match_on_the_optical_axis_gives_its_own_pose():
    vertices, faces, centre, size = _chair()
    templates = edge_templates(mesh_edges(vertices, faces), centre, size, views=20, points=32)
    match = TemplateMatch(1.0, 7, np.radians(40.0), 2.0, K[:2, 2].copy())
    pose = template_pose(templates, match, K)
    c, s = np.cos(np.radians(40.0)), np.sin(np.radians(40.0))
    roll = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert np.allclose(pose[:3, :3], roll @ templates.rotations[7])
    assert np.allclose(pose[:3, :3] @ centre + pose[:3, 3], (0, 0, templates.depth / 2))
    # Off the axis, the model's centre still projects onto the match's offset.
    match = TemplateMatch(1.0, 7, 0.3, 1.5, np.array([40.0, 200.0]))
    pose = template_pose(templates, match, K)
    assert np.allclose(project(K, pose, centre[None])[0], (40.0, 200.0))


def test_the_rotation_of_a_chair_is_found_on_its_picture():
    vertices, faces, centre, size = _chair()
    templates = edge_templates(mesh_edges(vertices, faces), centre, size)
    truth = np.eye(4)
    # Between the templates' directions and rolls: none of them is the answer exactly.
    c, s = np.cos(np.radians(16.0)), np.sin(np.radians(16.0))
    truth[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ look_along(
        np.array([0.62, -0.55, -0.41]))
    truth[:3, 3] = np.array([0.1, -0.05, 2.2 * size]) - truth[:3, :3] @ centre
    photo = flat_shaded(vertices, faces, truth, K, 256)
    ys, xs = np.nonzero(photo[..., 0] > 20)
    box = (xs.min(), ys.min(), xs.max(), ys.max())
    found = match_templates(photo_edge_field(photo), templates, K, box, count=3)
    assert found[0].score >= found[1].score >= found[2].score
    best = template_pose(templates, found[0], K)
    assert np.degrees(geodesic_distance(best[:3, :3], truth[:3, :3])) < 15.0
    assert np.linalg.norm(project(K, best, centre[None]) - project(K, truth, centre[None])) < 8
    assert abs(best[2, 3] / truth[2, 3] - 1) < 0.1
    # A blank photo matches nothing.
    blank = photo_edge_field(np.zeros((256, 256, 3), np.uint8))
    assert match_templates(blank, templates, K, box, count=1)[0].score == 0.0


def _every_roll_scored(field, templates, K, box, rolls, tau_px):
    """Reference: every template at every roll scored in numpy, (V, R) scores, scales and
    (V, R, 2) offsets, 0 for views without edges."""
    angles = np.arange(rolls) * 2 * np.pi / rolls
    closeness = field.closeness(float(tau_px))
    h, w = closeness.shape
    # As the compiled loop: points turned in float64, the float32 normals' products with
    # the float32 gradient in float32.
    points = templates.points.astype(np.float64)
    normals = templates.normals
    c, s = np.cos(angles)[None, :, None], np.sin(angles)[None, :, None]
    x = c * points[:, None, :, 0] - s * points[:, None, :, 1]  # (V, R, P)
    y = s * points[:, None, :, 0] + c * points[:, None, :, 1]
    fx, fy = K[0, 0], K[1, 1]
    scale = np.maximum((box[2] - box[0]) / np.maximum((x.max(2) - x.min(2)) * fx, 1e-9),
                       (box[3] - box[1]) / np.maximum((y.max(2) - y.min(2)) * fy, 1e-9))
    ox = (box[0] + box[2]) / 2 - scale * (x.min(2) + x.max(2)) / 2 * fx
    oy = (box[1] + box[3]) / 2 - scale * (y.min(2) + y.max(2)) / 2 * fy
    col = np.round(x * scale[..., None] * fx + ox[..., None]).astype(int)
    row = np.round(y * scale[..., None] * fy + oy[..., None]).astype(int)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    col, row = np.clip(col, 0, w - 1), np.clip(row, 0, h - 1)
    g = field.gradient[row, col]
    nx, ny = normals[:, None, :, 0], normals[:, None, :, 1]
    cos = c * (g[..., 0] * nx + g[..., 1] * ny) + s * (g[..., 1] * nx - g[..., 0] * ny)
    score = np.where(inside, closeness[row, col] * np.abs(cos), 0.0).mean(axis=2)
    score = np.where(templates.valid[:, None], score, 0.0)
    return score, scale, np.stack([ox, oy], axis=-1)


@pytest.mark.parametrize("threads", [1, 2])
def test_the_best_templates_are_those_of_every_roll_scored(threads):
    """The compiled loop stops summing rolls that cannot enter the best: its best matches
    are those of scoring every template at every roll, with their rolls, scales and offsets."""
    vertices, faces, centre, size = _chair()
    templates = edge_templates(mesh_edges(vertices, faces), centre, size, views=60, points=48)
    truth = np.eye(4)
    truth[:3, :3] = look_along(np.array([0.3, -0.7, -0.5]))
    truth[:3, 3] = np.array([0.05, 0.0, 2.5 * size]) - truth[:3, :3] @ centre
    photo = flat_shaded(vertices, faces, truth, K, 256)
    ys, xs = np.nonzero(photo[..., 0] > 20)
    box = (xs.min(), ys.min(), xs.max(), ys.max())
    field = photo_edge_field(photo)
    found = match_templates(field, templates, K, box, rolls=24, tau_px=6.0, count=10,
                            threads=threads)
    score, scale, offset = _every_roll_scored(field, templates, K, box, 24, 6.0)
    roll = score.argmax(axis=1)
    per_view = score.max(axis=1)
    expected = np.argsort(-per_view)[:10]
    assert [m.view for m in found] == list(expected)
    for m in found:
        assert m.score == pytest.approx(per_view[m.view], abs=1e-12)
        assert m.roll == pytest.approx(roll[m.view] * 2 * np.pi / 24)
        assert m.scale == pytest.approx(scale[m.view, roll[m.view]], rel=1e-12)
        assert np.allclose(m.offset, offset[m.view, roll[m.view]], atol=1e-9)
