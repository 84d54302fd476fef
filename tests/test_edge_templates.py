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
