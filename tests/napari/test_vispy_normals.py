"""The bincount vertex normals the workbench gives vispy equal the scatter-add definition."""

import numpy as np
import pytest
import trimesh

from workbench.napari import _vispy_normals


def scatter_added_normals(face_normals, faces, count):
    """The definition, independently of vispy: each vertex's face normals summed one by one,
    normalised; zero where no face uses the vertex."""
    summed = np.zeros((count, 3))
    for face, normal in zip(faces, face_normals):
        for vertex in face:
            summed[vertex] += normal
    norms = np.linalg.norm(summed, axis=1)
    summed[norms > 0] /= norms[norms > 0, None]
    return summed


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_vertex_normals_equal_the_scatter_added_sum(dtype):
    mesh = trimesh.creation.icosphere(subdivisions=2)
    vertices = np.vstack([mesh.vertices, [[9.0, 9.0, 9.0]]]).astype(dtype)  # one vertex no face uses
    faces = np.vstack([mesh.faces, [[0, 0, 1]]])  # and a degenerate face (zero normal)
    corners = vertices[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = _vispy_normals.vertex_normals(face_normals, faces, vertices)
    assert normals.dtype == dtype and normals.shape == vertices.shape
    np.testing.assert_allclose(normals, scatter_added_normals(face_normals, faces, len(vertices)), atol=1e-6)
    assert np.all(normals[-1] == 0)
    # outward on a sphere: each unit normal is close to the radial direction
    radial = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    assert np.min(np.einsum("ij,ij->i", normals[:-1], radial)) > 0.99


def test_vispy_meshes_use_them_once_installed():
    from vispy.geometry import meshdata

    assert _vispy_normals.install() and _vispy_normals.install()  # idempotent
    assert meshdata._compute_vertex_normals is _vispy_normals.vertex_normals
    mesh = trimesh.creation.annulus(r_min=1.0, r_max=2.0, height=1.0)
    data = meshdata.MeshData(vertices=mesh.vertices.astype(np.float32), faces=mesh.faces.astype(np.uint32))
    corners = mesh.vertices[mesh.faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    np.testing.assert_allclose(data.get_vertex_normals(), scatter_added_normals(face_normals, mesh.faces, len(mesh.vertices)), atol=1e-5)


def test_wrong_shapes_are_refused_as_vispy_refuses_them():
    with pytest.raises(ValueError, match="faces"):
        _vispy_normals.vertex_normals(np.zeros((2, 3)), np.zeros((2, 4), int), np.zeros((3, 3)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_face_normals_equal_vispys_bit_for_bit(dtype):
    rng = np.random.default_rng(7)
    corners = (rng.normal(size=(5000, 3, 3)) * 40.0).astype(dtype)
    corners[0, 2] = corners[0, 1]  # a degenerate face
    mine = _vispy_normals.face_normals(corners)
    assert mine.dtype == dtype and mine.shape == (5000, 3)
    np.testing.assert_array_equal(mine, _vispys_face_normals(corners))
    _vispy_normals.install()
    np.testing.assert_array_equal(mine, _vispy_normals.REPLACED["_compute_face_normals"](corners))  # vispy's own
    np.testing.assert_array_equal(mine[0], 0)
    with pytest.raises(ValueError, match="corners"):
        _vispy_normals.face_normals(np.zeros((2, 3)))


def _vispys_face_normals(vertices):
    """vispy 0.17's ``_compute_face_normals``, as it is before :func:`install`."""
    return np.cross(vertices[:, 1] - vertices[:, 0], vertices[:, 2] - vertices[:, 0])


def test_vispy_meshes_use_the_face_normals_once_installed():
    from vispy.geometry import meshdata

    assert _vispy_normals.install()
    assert meshdata._compute_face_normals is _vispy_normals.face_normals
    mesh = trimesh.creation.icosphere(subdivisions=2)
    data = meshdata.MeshData(vertices=mesh.vertices.astype(np.float32), faces=mesh.faces.astype(np.uint32))
    np.testing.assert_array_equal(data.get_face_normals(), _vispys_face_normals(mesh.vertices.astype(np.float32)[mesh.faces]))


def test_the_mesh_gathers_equal_vispys_element_for_element():
    """napari hands vispy reversed (negative-stride) faces; the ``np.take`` gathers give vispy's
    arrays exactly, and refuse an out-of-range face as vispy's indexing does."""
    from vispy.geometry import meshdata

    assert _vispy_normals.install()
    assert meshdata.MeshData.get_vertices is _vispy_normals.get_vertices
    assert meshdata.MeshData.get_vertex_normals is _vispy_normals.get_vertex_normals
    theirs = {name: _vispy_normals.REPLACED[f"MeshData.{name}"] for name in ("get_vertices", "get_vertex_normals")}
    mesh = trimesh.creation.icosphere(subdivisions=3)
    vertices = np.asarray(mesh.vertices[:, ::-1], dtype=np.float32)
    faces = np.asarray(mesh.faces)[:, ::-1]
    mine_data, their_data = (meshdata.MeshData(vertices=vertices, faces=faces) for _ in range(2))
    for indexed in (None, "faces"):
        np.testing.assert_array_equal(mine_data.get_vertices(indexed=indexed), theirs["get_vertices"](their_data, indexed=indexed))
        mine, vispys = mine_data.get_vertex_normals(indexed=indexed), theirs["get_vertex_normals"](their_data, indexed=indexed)
        assert mine.dtype == vispys.dtype
        np.testing.assert_array_equal(mine, vispys)
    assert mine_data.get_vertex_normals(indexed="faces") is mine_data.get_vertex_normals(indexed="faces")  # cached, as vispy's
    with pytest.raises(ValueError, match="indexing mode"):
        mine_data.get_vertex_normals(indexed="edges")
    broken = meshdata.MeshData(vertices=vertices, faces=np.vstack([faces, [[0, 1, len(vertices)]]]))
    with pytest.raises(IndexError):
        broken.get_vertices(indexed="faces")
