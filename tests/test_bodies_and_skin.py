"""Rigid bodies and skin without a GUI (issue 17, item 4): the inertia ellipsoid against the
closed form of the equivalent homogeneous ellipsoid, density <-> mass on an analytic cylinder
mesh, the rigid-body and skin editors behind the docks, and what the model view draws of
wrapping surfaces, attachments and inertia ellipsoids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.entities import Model, load_model, save_model
from workbench.model.geometry import cylinder_inertia, cylinder_surface, equivalent_ellipsoid, inertia_ellipsoid, sphere_surface

RADIUS_MM, HEIGHT_MM = 12.0, 80.0  # the analytic cylinder bone
DENSITY = 1100.0  # kg/m^3


def random_rotation(seed):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix()


def frame_of(rotation, origin):
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = rotation, origin
    return frame


# -- the inertia ellipsoid -------------------------------------------------------------------------
def closed_form_semi_axes(mass, moments):
    """a = sqrt(5 / (2 m) (I_y + I_z - I_x)) and its two permutations."""
    ix, iy, iz = moments
    return np.sqrt(5 / (2 * mass) * np.array([iy + iz - ix, iz + ix - iy, ix + iy - iz]))


def test_a_cylinders_inertia_ellipsoid_has_the_closed_form_semi_axes():
    """Cylinder r, h: I_x = I_y = m (r^2/4 + h^2/12), I_z = m r^2/2, so the ellipsoid's
    semi-axes are r sqrt(5)/2 across and h sqrt(5/12) along the axis."""
    mass = 0.8
    semi, axes = equivalent_ellipsoid(mass, cylinder_inertia(mass, RADIUS_MM, HEIGHT_MM))
    along = np.argmax(np.abs(axes[2]))  # the principal axis along the cylinder's z
    np.testing.assert_allclose(semi[along], HEIGHT_MM * np.sqrt(5 / 12), rtol=1e-12)
    np.testing.assert_allclose(np.delete(semi, along), [RADIUS_MM * np.sqrt(5) / 2] * 2, rtol=1e-12)
    assert np.linalg.det(axes) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_ellipsoid_mesh_lies_on_the_closed_form_ellipsoid_and_has_the_bodys_inertia(seed):
    """A body with principal moments (40, 55, 70) kg mm^2 turned by a random rotation in an
    inertial frame placed anywhere in the bone: every vertex of the drawing satisfies
    (x/a)^2 + (y/b)^2 + (z/c)^2 = 1 in the principal frame (closed-form a, b, c), and the mesh
    filled homogeneously at the body's mass has the body's inertia (to the icosphere's faceting)."""
    mass, moments = 0.5, np.array([40.0, 55.0, 70.0])
    turn = random_rotation(seed)
    inertia = turn @ np.diag(moments) @ turn.T  # in the inertial frame
    frame = frame_of(random_rotation(seed + 10), [30.0, -12.0, 250.0])  # the inertial frame in the bone
    vertices, faces = inertia_ellipsoid(mass, inertia, frame, subdivisions=4)
    semi = closed_form_semi_axes(mass, moments)
    principal = (vertices - frame[:3, 3]) @ frame[:3, :3] @ turn  # bone -> inertial -> principal coordinates
    np.testing.assert_allclose(((principal / semi) ** 2).sum(axis=1), 1.0, atol=1e-9)
    mesh = trimesh.Trimesh(vertices, faces)
    assert mesh.is_volume
    mesh.density = mass / mesh.volume
    np.testing.assert_allclose(mesh.center_mass, frame[:3, 3], atol=1e-6)
    in_frame = frame[:3, :3].T @ mesh.moment_inertia @ frame[:3, :3]
    np.testing.assert_allclose(in_frame, inertia, atol=0.003 * moments.max())  # measured 0.12-0.14 %


def test_an_inertia_no_body_can_have_is_refused():
    with pytest.raises(WorkbenchError, match="triangle inequality"):
        equivalent_ellipsoid(1.0, np.diag([1.0, 1.0, 3.0]))
    with pytest.raises(WorkbenchError, match="positive mass"):
        equivalent_ellipsoid(0.0, np.eye(3))


def test_cylinder_and_sphere_drawings_have_their_size_in_their_frame():
    frame = frame_of(random_rotation(4), [5.0, 6.0, 7.0])
    vertices, _ = cylinder_surface(3.0, 20.0, frame, sections=64)
    local = (vertices - frame[:3, 3]) @ frame[:3, :3]
    np.testing.assert_allclose(np.abs(local[:, 2]).max(), 10.0)
    rim = np.abs(np.abs(local[:, 2]) - 10.0) < 1e-9
    np.testing.assert_allclose(np.hypot(local[rim, 0], local[rim, 1]).max(), 3.0)
    vertices, _ = sphere_surface(4.0, frame)
    np.testing.assert_allclose(np.linalg.norm(vertices - frame[:3, 3], axis=1), 4.0)


# -- density <-> mass ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cylinder_mesh():
    """An analytic cylinder bone: r = 12 mm, h = 80 mm, 512 sections, turned and moved."""
    mesh = trimesh.creation.cylinder(radius=RADIUS_MM, height=HEIGHT_MM, sections=512)
    mesh.apply_transform(frame_of(random_rotation(7), [10.0, 20.0, 30.0]))
    return mesh


def test_mass_from_density_uses_the_fitted_cylinders_volume(cylinder_mesh):
    from workbench_rigid_bodies import cylinder_volume_mm3, density_from_mass, fit_cylinder, mass_from_density

    _, radius, height = fit_cylinder(cylinder_mesh)
    assert (radius, height) == pytest.approx((RADIUS_MM, HEIGHT_MM), abs=1e-6)
    volume = cylinder_volume_mm3(radius, height)
    exact = DENSITY * np.pi * RADIUS_MM**2 * HEIGHT_MM * 1e-9  # kg
    assert mass_from_density(DENSITY, volume) == pytest.approx(exact, rel=1e-9)
    assert density_from_mass(exact, volume) == pytest.approx(DENSITY, rel=1e-9)
    # the polygon's own volume is pi r^2 h times sin(2 pi/n) n / (2 pi)
    assert cylinder_mesh.volume == pytest.approx(volume * np.sin(2 * np.pi / 512) * 512 / (2 * np.pi), rel=1e-9)
    with pytest.raises(WorkbenchError, match="positive"):
        mass_from_density(-1.0, volume)


@pytest.fixture()
def cylinder_model(tmp_path, cylinder_mesh):
    """A model of one bone whose mesh is the analytic cylinder (bone frame = O0), sharing the
    ulna/radius-like cylinder with a second bone."""
    other = trimesh.creation.box(extents=(5.0, 5.0, 5.0))
    body = {"mass_kg": 0.4, "inertia_kg_mm2": np.diag([10.0, 10.0, 5.0]).tolist(), "shared_with": ["other"]}
    model = Model.model_validate({"bones": [{"name": "shaft", "mesh": "meshes/shaft.ply", "rigid_body": body},
                                            {"name": "other", "mesh": "meshes/other.ply", "rigid_body": {**body, "shared_with": ["shaft"]}}]})
    return save_model(model, tmp_path / "model.json", meshes={"meshes/shaft.ply": cylinder_mesh, "meshes/other.ply": other})


def test_the_rigid_body_editor_fits_sets_and_saves(cylinder_model, tmp_path):
    from workbench_rigid_bodies.editor import RigidBodyEditor

    editor = RigidBodyEditor.open(cylinder_model)
    assert editor.cylinder("shaft") is None  # the stored body has no cylinder
    with pytest.raises(WorkbenchError, match="fit one first"):
        editor.body("shaft", DENSITY, "density")
    cylinder = editor.fit("shaft")
    np.testing.assert_allclose(np.abs(cylinder.frame[:3, 2] @ random_rotation(7)[:, 2]), 1.0, atol=1e-9)  # the axis
    body = editor.set("shaft", DENSITY, "density")
    assert body.mass_kg == pytest.approx(DENSITY * np.pi * cylinder.radius_mm**2 * cylinder.height_mm * 1e-9, rel=1e-12)
    mass = DENSITY * np.pi * RADIUS_MM**2 * HEIGHT_MM * 1e-9
    assert body.mass_kg == pytest.approx(mass, rel=1e-5)  # the PLY's float32 vertices: the fit to ~1e-6 mm
    np.testing.assert_allclose(body.inertia_kg_mm2, np.diag([mass * (RADIUS_MM**2 / 4 + HEIGHT_MM**2 / 12)] * 2 + [mass * RADIUS_MM**2 / 2]), rtol=1e-6)
    assert editor.model.bone("other").rigid_body.shared_with == []  # no longer shares with the shaft
    saved = load_model(editor.save(tmp_path / "out" / "model.json"))
    assert saved.bone("shaft").rigid_body.mass_kg == pytest.approx(body.mass_kg, rel=1e-12)
    assert saved.bone("shaft").rigid_body.cylinder.radius_mm == pytest.approx(RADIUS_MM, abs=1e-4)
    # by mass: the stored cylinder is used again
    assert editor.set("shaft", 2.5, "mass").mass_kg == 2.5


# -- skin ----------------------------------------------------------------------------------------
R_OUT, R_IN = 30.0, 26.0
SKIN_CENTRE = np.array([5.0, -40.0, 100.0])


@pytest.fixture(scope="module")
def spheres(tmp_path_factory):
    """Two concentric spheres (outer r = 30 mm, inner r = 26 mm, a different subdivision so no
    vertex lines up) as PLY files, and how far the inner mesh dips inside its sphere (mm)."""
    folder = tmp_path_factory.mktemp("spheres")
    outer = trimesh.creation.icosphere(subdivisions=4, radius=R_OUT)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=R_IN)
    inner.apply_transform(frame_of(random_rotation(3), [0.0, 0.0, 0.0]))
    for mesh in (outer, inner):
        mesh.apply_translation(SKIN_CENTRE)
    outer.export(folder / "outer.ply")
    inner.export(folder / "inner.ply")
    normals = inner.face_normals
    sag = R_IN - float(np.min(np.einsum("ij,ij->i", inner.triangles_center - SKIN_CENTRE, normals)))
    return folder / "outer.ply", folder / "inner.ply", sag


def test_concentric_spheres_are_r_out_minus_r_in_thick(spheres, tmp_path):
    from workbench_skin.editor import SkinEditor, thickness_summary

    outer, inner, sag = spheres
    assert 0 < sag < 0.2
    path = save_model(Model(), tmp_path / "model.json")
    editor = SkinEditor.open(path)
    summary = editor.attach(outer, inner, name="arm_skin")
    assert R_OUT - R_IN - 1e-9 <= summary["min"] <= summary["median"] <= summary["max"] <= R_OUT - R_IN + sag + 1e-9
    assert summary == thickness_summary(editor.thickness_map("arm_skin")[2])
    saved = SkinEditor.open(editor.save(tmp_path / "saved" / "model.json"))
    vertices, faces, thickness = saved.thickness_map("arm_skin")  # read back from the PLY attribute
    np.testing.assert_allclose(np.linalg.norm(vertices - SKIN_CENTRE, axis=1), R_OUT, rtol=1e-6)
    np.testing.assert_allclose(thickness, editor.thickness_map("arm_skin")[2], atol=1e-5)  # float32 in the file
    (skin,) = saved.model.skins
    assert skin.thickness_mm["min"] == pytest.approx(summary["min"]) and skin.thickness_mm["max"] == pytest.approx(summary["max"])
    with pytest.raises(WorkbenchError, match="no skin"):
        saved.thickness_map("skin")


def test_a_thickness_map_without_the_attribute_is_computed_from_the_inner_surface(spheres, tmp_path):
    from workbench.model.entities import Skin
    from workbench_skin.editor import SkinEditor

    outer, inner, sag = spheres
    model = Model(skins=[Skin(name="skin", outer="skin/outer.ply", inner="skin/inner.ply")])
    path = save_model(model, tmp_path / "model.json", meshes={"skin/outer.ply": trimesh.load(outer), "skin/inner.ply": trimesh.load(inner)})
    _, _, thickness = SkinEditor.open(path).thickness_map("skin")
    assert R_OUT - R_IN - 1e-9 <= thickness.min() and thickness.max() <= R_OUT - R_IN + sag + 1e-9


def test_thickness_summary_needs_values():
    from workbench_skin.editor import thickness_summary

    assert thickness_summary([1.0, 2.0, 4.0]) == {"min": 1.0, "median": 2.0, "mean": 7 / 3, "max": 4.0}
    with pytest.raises(WorkbenchError):
        thickness_summary([])


# -- the model view's new layers -----------------------------------------------------------------
@pytest.fixture(scope="module")
def template():
    from workbench.model.template import upper_limb

    model, _ = upper_limb()
    return model


def test_the_model_view_places_wrap_surfaces_attachments_and_ellipsoids_at_the_posture(template):
    from workbench.napari.model_view import attachment_points, inertia_ellipsoid_mesh, wrap_surface_mesh

    posture = kin.forward_kinematics(template, {"UH": {"theta_u": -100.0}})
    points = attachment_points(template, posture)[:, ::-1]  # back to (x, y, z)
    for attachment, point in zip(template.attachments, points):
        np.testing.assert_allclose(point, (posture.bones[attachment.bone] @ np.append(attachment.centroid, 1.0))[:3])
    vertices, faces = wrap_surface_mesh(template, posture)
    vertices = vertices[:, ::-1]
    sphere = template.wrap_surfaces[[w.type for w in template.wrap_surfaces].index("sphere")]
    centre = (posture.bones[sphere.bone] @ np.asarray(sphere.frame))[:3, 3]
    on_sphere = np.abs(np.linalg.norm(vertices - centre, axis=1) - sphere.radius_mm) < 1e-9
    assert on_sphere.sum() == len(sphere_surface(1.0, np.eye(4), subdivisions=2)[0])  # every vertex of the sphere, no other
    assert faces.max() == len(vertices) - 1
    vertices, _ = inertia_ellipsoid_mesh(template, posture)
    bodies = [b for b in template.bones if b.rigid_body is not None]
    assert len(vertices) == len(bodies) * len(sphere_surface(1.0, np.eye(4), subdivisions=2)[0])
    # the radius's ellipsoid is centred on its centre of mass, moved with the elbow
    count = len(vertices) // len(bodies)
    index = [b.name for b in bodies].index("radius")
    com = (posture.bones["radius"] @ np.asarray(template.bone("radius").rigid_body.inertial_frame))[:3, 3]
    np.testing.assert_allclose(vertices[index * count:(index + 1) * count, ::-1].mean(axis=0), com, atol=1e-6)
    assert inertia_ellipsoid_mesh(Model(), kin.forward_kinematics(Model())) is None


# -- the docks' manifests -------------------------------------------------------------------------
@pytest.mark.parametrize("plugin", sorted(p.parent.parent.name for p in (Path(__file__).parents[1] / "plugins").glob("*/workbench_*/napari.yaml")))
def test_a_plugins_napari_manifest_is_declared_for_a_fresh_install(plugin):
    """What ``pip install -e plugins/<name>`` (scripts/setup) registers: the ``napari.manifest``
    entry point names the package's ``napari.yaml``, which is package data, is a valid npe2
    manifest of the same name, and names callables (widget classes, readers) that exist."""
    import importlib
    import tomllib

    npe2 = pytest.importorskip("npe2")
    pytest.importorskip("magicgui")
    folder = Path(__file__).parents[1] / "plugins" / plugin
    project = tomllib.loads((folder / "pyproject.toml").read_text())
    package = project["tool"]["setuptools"]["packages"][0]
    assert project["project"]["entry-points"]["napari.manifest"] == {plugin: f"{package}:napari.yaml"}
    assert "napari.yaml" in project["tool"]["setuptools"]["package-data"][package]
    manifest = npe2.PluginManifest.from_file(folder / package / "napari.yaml")
    assert manifest.name == project["project"]["name"] == plugin
    for command in manifest.contributions.commands:
        module, name = command.python_name.split(":")
        assert callable(getattr(importlib.import_module(module), name))
