"""Finding CAD files and refusing broken ones, each with its own reason."""

import numpy as np
import pytest

from rgb2cad.pipeline.meshes import MeshError, find_cad_files, load_mesh

GOOD_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def write_bad_meshes(folder):
    """One file per failure case; returns {file name: words its error must contain}."""
    cases = {
        "garbage.ply": (b"\x00\x01 this is not a ply file", "unreadable"),
        "model.fbx": (b"Kaydara FBX Binary", "unknown format"),
        "empty.obj": (b"# no geometry\n", "empty"),
        "nan.obj": (b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
        "point.obj": (b"v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n", "zero extent"),
        "flat.obj": (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate"),
    }
    for name, (data, _) in cases.items():
        (folder / name).write_bytes(data)
    return {name: words for name, (_, words) in cases.items()}


def test_each_bad_mesh_gets_its_reason(tmp_path):
    for name, words in write_bad_meshes(tmp_path).items():
        with pytest.raises(MeshError) as info:
            load_mesh(tmp_path / name)
        message = str(info.value)
        assert name in message and words in message, message
        assert "\n" not in message


def test_good_mesh_keeps_file_coordinates_and_drops_degenerate_faces(tmp_path):
    path = tmp_path / "tet.obj"
    path.write_text(GOOD_OBJ.replace("v 0 0 0", "v 10 20 30", 1) + "f 1 1 2\n")
    mesh = load_mesh(path)
    assert len(mesh.faces) == 4
    np.testing.assert_allclose(mesh.bounds, [[0, 0, 0], [10, 20, 30]])


def test_find_cad_files_ids_are_relative_paths(tmp_path):
    (tmp_path / "chairs" / "ikea").mkdir(parents=True)
    (tmp_path / "chairs" / "ikea" / "a.obj").write_text(GOOD_OBJ)
    (tmp_path / "b.STL").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("not a mesh")
    (tmp_path / "texture.png").write_bytes(b"")
    ids = [f.object_id for f in find_cad_files(tmp_path)]
    assert ids == ["b", "chairs/ikea/a"]


def test_same_id_twice_is_refused(tmp_path):
    (tmp_path / "a.obj").write_text(GOOD_OBJ)
    (tmp_path / "a.ply").write_text("")
    with pytest.raises(MeshError, match="share the object id"):
        find_cad_files(tmp_path)


def test_decimation_keeps_a_dense_surface_closed():
    """A dense scan-like mesh decimated for the repository's outline stays closed: every edge
    shared by two faces (a subset of faces would leave borders that read as contours), and
    it keeps its shape."""
    import trimesh

    from rgb2cad.pipeline.meshes import decimate

    dense = trimesh.creation.icosphere(subdivisions=6, radius=50.0)  # 81920 faces
    vertices, faces = decimate(np.asarray(dense.vertices), np.asarray(dense.faces), 5000)
    assert 4000 <= len(faces) <= 5000
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()
    radius = np.linalg.norm(vertices, axis=1)
    assert np.abs(radius - 50.0).max() < 1.0
    same_v, same_f = decimate(vertices, faces, 5000)  # within the limit: unchanged
    assert same_v is vertices and same_f is faces


def _soup(vertices, faces):
    """The mesh with a vertex of its own for every corner of every face (as OBJ exports with
    a normal a corner write it): no two faces share a vertex index."""
    return vertices[faces].reshape(-1, 3), np.arange(3 * len(faces)).reshape(-1, 3)


def test_weld_merges_repeated_corners_into_shared_vertices():
    """A cube of 12 faces written as a soup of 36 corners welds back to its 8 vertices and 12
    faces, every edge shared by two faces; a face that welding collapses is dropped."""
    import trimesh

    from rgb2cad.pipeline.meshes import weld

    cube = trimesh.creation.box((2.0, 2.0, 2.0))
    soup_v, soup_f = _soup(np.asarray(cube.vertices), np.asarray(cube.faces))
    soup_v[1] += 1e-9  # within the tolerance: still the same corner
    vertices, faces = weld(soup_v, soup_f)
    assert len(vertices) == 8 and len(faces) == 12
    assert np.allclose(vertices[faces], np.asarray(cube.vertices)[cube.faces], atol=1e-8)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    assert (np.unique(edges, axis=0, return_counts=True)[1] == 2).all()
    sliver = np.vstack([soup_v, [[1, 1, 1], [1, 1, 1 + 1e-9], [0, 0, 0]]])
    _, kept = weld(sliver, np.vstack([soup_f, [[36, 37, 38]]]))
    assert len(kept) == 12


def test_decimating_a_soup_keeps_its_surface():
    """A sphere written as a face soup decimates like the welded sphere: unwelded, quadric
    decimation shrinks each face on its own and loses most of the area."""
    import trimesh

    from rgb2cad.pipeline.meshes import decimate

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)  # 5120 faces
    soup_v, soup_f = _soup(np.asarray(sphere.vertices), np.asarray(sphere.faces))
    vertices, faces = decimate(soup_v, soup_f, 1000)
    assert 800 <= len(faces) <= 1000
    area = trimesh.Trimesh(vertices, faces, process=False).area
    assert abs(area / sphere.area - 1.0) < 0.03
    assert np.abs(np.linalg.norm(vertices, axis=1) - 1.0).max() < 0.05


def test_weld_leaves_a_mesh_that_shares_its_vertices_as_it_was():
    """A mesh without repeated vertices comes back identical, its vertex order too (what is
    derived from it, and every pose estimated with it, stay the same)."""
    import trimesh

    from rgb2cad.pipeline.meshes import weld

    sphere = trimesh.creation.icosphere(subdivisions=2)
    shuffled = np.random.default_rng(0).permutation(len(sphere.vertices))
    vertices = np.asarray(sphere.vertices)[shuffled]
    faces = np.argsort(shuffled)[np.asarray(sphere.faces)]
    welded_v, welded_f = weld(vertices, faces)
    assert np.array_equal(welded_v, vertices) and np.array_equal(welded_f, faces)
