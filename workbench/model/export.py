"""Exports of the topological model: OpenSim 4.x ``.osim`` and plain tables (JSON or CSV).

OpenSim (model file version 40000): every bone is a ``Body`` whose frame is the bone's geometric
frame (bones no joint moves are welded to ``ground`` at their ``O0`` frame); every tree joint a
``CustomJoint`` between offset frames equal to the joint's reference and relative frames, its
spatial transform the model's ``Trans(x, y, z) R_Z(theta) R_X(phi) R_Y(psi)`` (body-fixed
rotations, right side with the mirrored signs as coefficients), free parameters as clamped
coordinates with their ranges (radians / metres) and rest as default; every action line a
``Thelen2003Muscle`` whose path points are its attachment centroids and whose maximal isometric
force is ``F = k * PCSA`` (k = the muscle's material strength, 0.7 MN/m^2 unless set).  The seed
gives no fibre/tendon architecture, so optimal fibre length and tendon slack length split the
rest path length 60 / 40 (stated in each muscle's comment).  Every wrapping surface is a
``WrapCylinder``, ``WrapSphere`` or ``WrapEllipsoid`` in its bone's ``WrapObjectSet`` (its frame as
``translation`` and body-fixed XYZ ``xyz_body_rotation``, radius, length or an ellipsoid's
semi-axes as ``dimensions``, ``quadrant``), and every line that wraps
over it names it in a ``PathWrap`` of its ``GeometryPath``, in the line's order.  Meshes are written as STL beside the
``.osim`` (OpenSim reads STL, not PLY), scaled mm -> m.  The scapulo-thoracic gliding contact
(an ellipsoid joint) closes a loop and has no OpenSim joint equivalent; it is left out, with a
comment.  Units: OpenSim metres, kg, kg m^2, radians; the model mm, kg mm^2, degrees.

The XML is built with :mod:`xml.etree.ElementTree` (no OpenSim needed to write it).
"""

from __future__ import annotations

import csv
import io
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.entities import Model
from workbench.model.paths import line_path

OSIM_VERSION = "40000"
FIBRE_SHARE = 0.6
MM = 1e-3


def max_isometric_force(model: Model, line_name: str) -> float | None:
    """``F = k * PCSA`` in newtons (k in MPa = N/mm^2, PCSA cm^2 = 100 mm^2), or ``None``
    when the action line has no PCSA."""
    line = model.action_line(line_name)
    if line.pcsa_cm2 is None:
        return None
    return model.muscle_of(line_name).strength_mpa * line.pcsa_cm2 * 100.0


def musculotendon_lengths(model: Model, line_name: str, posture=None) -> tuple[float, float]:
    """``(optimal fibre length, tendon slack length)`` of an action line (mm): its
    :class:`~workbench.model.entities.Musculotendon` values, or, for those unset, the 60 / 40
    split (:data:`FIBRE_SHARE`) of its path length at ``posture`` (default: the rest posture)."""
    line = model.action_line(line_name)
    stored = line.musculotendon
    fibre = stored.optimal_fibre_length_mm if stored else None
    tendon = stored.tendon_slack_length_mm if stored else None
    if fibre is None or tendon is None:
        length = line_path(model, posture if posture is not None else kin.forward_kinematics(model), line_name).length_mm
        fibre = FIBRE_SHARE * length if fibre is None else fibre
        tendon = (1 - FIBRE_SHARE) * length if tendon is None else tendon
    return fibre, tendon


def osim_name(name: str) -> str:
    """A name OpenSim accepts (no spaces, slashes, ``\\ * +`` or tabs)."""
    import re

    return re.sub(r"[\s/\\*+]+", "_", name).strip("_") or "model"


def _vec(values, scale: float = 1.0) -> str:
    return " ".join(f"{float(v) * scale:.10g}" for v in values)


def _sub(parent, tag: str, text=None, **attributes):
    element = ET.SubElement(parent, tag, attributes)
    if text is not None:
        element.text = str(text)
    return element


def _orientation(frame) -> str:
    """OpenSim offset-frame orientation: body-fixed X-Y-Z Euler angles (radians)."""
    import warnings

    with warnings.catch_warnings():  # at gimbal lock scipy's choice still reproduces the frame
        warnings.simplefilter("ignore", UserWarning)
        return _vec(Rotation.from_matrix(np.asarray(frame)[:3, :3]).as_euler("XYZ"))


# ----------------------------------------------------------------------------------------------
# OpenSim
# ----------------------------------------------------------------------------------------------
def osim_document(model: Model, *, geometry_folder: str | None = None) -> ET.ElementTree:
    """The ``.osim`` XML tree; ``geometry_folder`` (relative to the .osim) holds ``<bone>.stl``."""
    root = ET.Element("OpenSimDocument", Version=OSIM_VERSION)
    xml_model = _sub(root, "Model", name=osim_name(model.name))
    _sub(xml_model, "credits", "workbench topological model export")
    _sub(xml_model, "length_units", "meters")
    _sub(xml_model, "force_units", "N")
    _sub(xml_model, "gravity", "0 0 -9.80665")  # O0: z grows upwards
    _sub(xml_model, "Ground", name="ground")
    moved = {j.moving_bone for j in model.tree_joints()}
    bodies = _sub(_sub(xml_model, "BodySet", name="bodyset"), "objects")
    for bone in model.bones:
        _body(bodies, bone, geometry_folder, [w for w in model.wrap_surfaces if w.bone == bone.name])
    joints = _sub(_sub(xml_model, "JointSet", name="jointset"), "objects")
    for bone in model.bones:
        if bone.name not in moved:
            _weld(joints, bone)
    for joint in model.tree_joints():
        _custom_joint(joints, joint)
    for joint in model.joints:
        if joint.closes_loop:
            contact = f"ellipsoid gliding contact of {joint.moving_bone} on {joint.reference_bone}"
            joints.append(ET.Comment(f" joint {joint.name} ({contact}) closes a loop: not exported "))
    forces = _sub(_sub(xml_model, "ForceSet", name="forceset"), "objects")
    posture = kin.forward_kinematics(model)
    for line in model.action_lines:
        _muscle(forces, model, line, posture)
    ET.indent(root, space="  ")
    return ET.ElementTree(root)


def _body(parent, bone, geometry_folder, surfaces=()) -> None:
    body = _sub(parent, "Body", name=bone.name)
    rigid = bone.rigid_body
    if rigid is None:
        mass, centre, inertia = 0.0, np.zeros(3), np.zeros((3, 3))
    else:
        frame = np.asarray(rigid.inertial_frame)
        rotation = frame[:3, :3]
        mass, centre = rigid.mass_kg, frame[:3, 3]
        inertia = rotation @ np.asarray(rigid.inertia_kg_mm2) @ rotation.T * MM**2  # in the body frame
    _sub(body, "mass", f"{mass:.10g}")
    _sub(body, "mass_center", _vec(centre, MM))
    _sub(body, "inertia", _vec([inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]))
    if bone.mesh is not None and geometry_folder is not None:
        mesh = _sub(_sub(body, "attached_geometry"), "Mesh", name=f"{bone.name}_geometry")
        _sub(mesh, "socket_frame", f"/bodyset/{bone.name}")
        _sub(mesh, "scale_factors", "0.001 0.001 0.001")
        _sub(mesh, "mesh_file", f"{geometry_folder}/{bone.name}.stl")
    if surfaces:
        wraps = _sub(_sub(body, "WrapObjectSet", name="wrapobjectset"), "objects")
        for surface in surfaces:
            _wrap_object(wraps, surface)


def _wrap_object(parent, surface) -> None:
    element = _sub(parent, {"cylinder": "WrapCylinder", "sphere": "WrapSphere", "ellipsoid": "WrapEllipsoid"}[surface.type], name=surface.name)
    _sub(element, "xyz_body_rotation", _orientation(surface.frame))
    _sub(element, "translation", _vec(np.asarray(surface.frame)[:3, 3], MM))
    _sub(element, "quadrant", surface.quadrant)
    if surface.type == "ellipsoid":
        _sub(element, "dimensions", _vec(surface.semi_axes_mm, MM))
        return
    _sub(element, "radius", f"{surface.radius_mm * MM:.10g}")
    if surface.length_mm is not None:
        _sub(element, "length", f"{surface.length_mm * MM:.10g}")


def _offset_frame(frames, name: str, parent: str, frame) -> None:
    offset = _sub(frames, "PhysicalOffsetFrame", name=name)
    _sub(offset, "socket_parent", parent)
    _sub(offset, "translation", _vec(np.asarray(frame)[:3, 3], MM))
    _sub(offset, "orientation", _orientation(frame))


def _weld(parent, bone) -> None:
    weld = _sub(parent, "WeldJoint", name=f"{bone.name}_to_ground")
    _sub(weld, "socket_parent_frame", f"{bone.name}_in_ground")
    _sub(weld, "socket_child_frame", f"/bodyset/{bone.name}")
    _offset_frame(_sub(weld, "frames"), f"{bone.name}_in_ground", "/ground", bone.frame)


def _custom_joint(parent, joint) -> None:
    element = _sub(parent, "CustomJoint", name=joint.name)
    _sub(element, "socket_parent_frame", f"{joint.name}_reference")
    _sub(element, "socket_child_frame", f"{joint.name}_relative")
    coordinates = _sub(element, "coordinates")
    signs = {"left": (1, 1, 1), "right": (-1, 1, -1)}[joint.side]
    axes = [("rotation1", (0, 0, 1), joint.rotation[0], signs[0], True), ("rotation2", (1, 0, 0), joint.rotation[1], signs[1], True),
            ("rotation3", (0, 1, 0), joint.rotation[2], signs[2], True)]
    axes += [(f"translation{i + 1}", tuple(np.eye(3, dtype=int)[i]), joint.translation[i], 1, False) for i in range(3)]
    transform = _sub(element, "SpatialTransform")
    for axis_name, axis, parameter, sign, rotational in axes:
        scale = np.pi / 180 if rotational else MM
        transform_axis = _sub(transform, "TransformAxis", name=axis_name)
        if parameter.free:
            _coordinate(coordinates, parameter, scale, rotational)
            _sub(transform_axis, "coordinates", parameter.name)
            _sub(transform_axis, "axis", _vec(axis))
            _sub(_sub(transform_axis, "LinearFunction", name="function"), "coefficients", f"{sign} 0")
        else:
            _sub(transform_axis, "coordinates")
            _sub(transform_axis, "axis", _vec(axis))
            _sub(_sub(transform_axis, "Constant", name="function"), "value", f"{sign * parameter.rest * scale:.10g}")
    frames = _sub(element, "frames")
    _offset_frame(frames, f"{joint.name}_reference", f"/bodyset/{joint.reference_bone}", joint.reference_frame)
    _offset_frame(frames, f"{joint.name}_relative", f"/bodyset/{joint.moving_bone}", joint.relative_frame)


def _coordinate(parent, parameter, scale: float, rotational: bool) -> None:
    coordinate = _sub(parent, "Coordinate", name=parameter.name)
    _sub(coordinate, "motion_type", "rotational" if rotational else "translational")
    _sub(coordinate, "default_value", f"{parameter.rest * scale:.10g}")
    _sub(coordinate, "range", _vec([parameter.min, parameter.max], scale))
    _sub(coordinate, "clamped", "true")
    _sub(coordinate, "locked", "false")


def _muscle(parent, model: Model, line, posture) -> None:
    force = max_isometric_force(model, line.name)
    if force is None:
        raise WorkbenchError(f"action line {line.name!r}: has no PCSA, so no maximal isometric force for OpenSim")
    points = [model.attachment(name) for name in line.attachments]
    fibre, tendon = musculotendon_lengths(model, line.name, posture)
    architecture = line.musculotendon
    if architecture is None or architecture.optimal_fibre_length_mm is None or architecture.tendon_slack_length_mm is None:
        length = line_path(model, posture, line.name).length_mm
        split = f"fibre/tendon = {FIBRE_SHARE:.0%}/{1 - FIBRE_SHARE:.0%} of the rest path length {length:.1f} mm where unset (assumed)"
    else:
        split = f"fibre {fibre:.1f} mm, tendon slack {tendon:.1f} mm (set in the model)"
    parent.append(ET.Comment(f" {line.name} of {model.muscle_of(line.name).name}: F = k PCSA = {force:.1f} N; {split} "))
    muscle = _sub(parent, "Thelen2003Muscle", name=line.name)
    path = _sub(muscle, "GeometryPath", name="path")
    path_points = _sub(_sub(path, "PathPointSet"), "objects")
    for index, attachment in enumerate(points):
        point = _sub(path_points, "PathPoint", name=f"{line.name}-P{index + 1}")
        _sub(point, "socket_parent_frame", f"/bodyset/{attachment.bone}")
        _sub(point, "location", _vec(attachment.centroid, MM))
    if line.wrap_surfaces:
        wraps = _sub(_sub(path, "PathWrapSet"), "objects")
        for surface in line.wrap_surfaces:
            wrap = _sub(wraps, "PathWrap", name=f"{line.name}-{surface}")
            _sub(wrap, "wrap_object", surface)
            _sub(wrap, "method", "hybrid")
            _sub(wrap, "range", "-1 -1")
    _sub(muscle, "max_isometric_force", f"{force:.6g}")
    _sub(muscle, "optimal_fiber_length", f"{fibre * MM:.6g}")
    _sub(muscle, "tendon_slack_length", f"{tendon * MM:.6g}")
    _sub(muscle, "pennation_angle_at_optimal", f"{np.radians(architecture.pennation_deg if architecture else 0.0):.6g}")
    if architecture is not None:
        _sub(muscle, "max_contraction_velocity", f"{architecture.max_contraction_velocity:.6g}")
        _sub(muscle, "FmaxTendonStrain", f"{architecture.tendon_strain_at_max:.6g}")
    _sub(muscle, "default_activation", f"{max(line.activation, 0.01):.6g}")


def export_osim(model: Model, out: str | Path, *, model_dir: str | Path, force: bool = False) -> Path:
    """Write ``out`` (.osim) and its STL geometry folder ``<stem>_geometry`` atomically (that
    folder is replaced only if the workbench wrote it, unless ``force``)."""
    from workbench.io import atomic_folder, atomic_path, check_replaceable
    from workbench.surfaces.mesh import read_mesh, write_mesh

    out = Path(out)
    folder_name = f"{out.stem}_geometry"
    check_replaceable(out.parent / folder_name, force=force)
    meshes = {b.name: read_mesh(Path(model_dir) / b.mesh) for b in model.bones if b.mesh is not None}
    tree = osim_document(model, geometry_folder=folder_name if meshes else None)
    if meshes:
        with atomic_folder(out.parent / folder_name, force=force) as folder:
            for name, mesh in meshes.items():
                write_mesh(mesh, folder / f"{name}.stl")
    with atomic_path(out) as tmp:
        tree.write(tmp, encoding="UTF-8", xml_declaration=True)
    return out


# ----------------------------------------------------------------------------------------------
# plain tables
# ----------------------------------------------------------------------------------------------
def tables(model: Model) -> dict[str, list[dict]]:
    """Joints (limits), bodies (rigid-body properties) and path points (``O0`` mm at rest, with
    F = k PCSA) as lists of flat rows."""
    posture = kin.forward_kinematics(model)
    joints = [
        {"joint": j.name, "type": j.type, "side": j.side, "reference_bone": j.reference_bone, "moving_bone": j.moving_bone,
         "parameter": p.name, "unit": "mm" if p in j.translation else "deg", "min": p.min, "max": p.max, "rest": p.rest}
        for j in model.joints for p in j.parameters() if p.free
    ]
    bodies = []
    for bone in model.bones:
        rigid = bone.rigid_body
        centre = (posture.bones[bone.name] @ np.asarray(rigid.inertial_frame))[:3, 3] if rigid else [None] * 3
        inertia = np.diag(rigid.inertia_kg_mm2) if rigid else [None] * 3
        bodies.append({"bone": bone.name, "mesh": bone.mesh, "placeholder": bone.placeholder, "mass_kg": rigid.mass_kg if rigid else None,
                       "com_x_mm": centre[0], "com_y_mm": centre[1], "com_z_mm": centre[2],
                       "inertia_1_kg_mm2": inertia[0], "inertia_2_kg_mm2": inertia[1], "inertia_3_kg_mm2": inertia[2]})
    points = []
    for line in model.action_lines:
        for order, name in enumerate(line.attachments):
            attachment = model.attachment(name)
            x, y, z = (posture.bones[attachment.bone] @ np.append(attachment.centroid, 1.0))[:3]
            points.append({"muscle": model.muscle_of(line.name).name, "action_line": line.name, "order": order, "attachment": name,
                           "kind": attachment.kind, "bone": attachment.bone, "x_mm": x, "y_mm": y, "z_mm": z,
                           "triangles": len(attachment.triangles), "pcsa_cm2": line.pcsa_cm2,
                           "max_isometric_force_n": max_isometric_force(model, line.name)})
    return {"joints": _plain(joints), "bodies": _plain(bodies), "path_points": _plain(points)}


def _plain(rows: list[dict]) -> list[dict]:
    """numpy scalars -> Python floats, so the rows serialise as JSON."""
    return [{key: float(value) if isinstance(value, np.floating) else value for key, value in row.items()} for row in rows]


def export_tables(model: Model, out: str | Path, *, format: str, force: bool = False) -> Path:
    """``format="json"``: one JSON file of the tables; ``"csv"``: a folder of ``<table>.csv``
    (replaced only if the workbench wrote it, unless ``force``)."""
    from workbench.io import atomic_folder, write_json

    out = Path(out)
    data = tables(model)
    if format == "json":
        return write_json(out, {"format": "workbench.model-tables/1", "units": model.units} | data)
    with atomic_folder(out, force=force) as folder:
        for name, rows in data.items():
            buffer = io.StringIO()
            writer = csv.DictWriter(buffer, fieldnames=list(rows[0]) if rows else ["empty"], lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
            (folder / f"{name}.csv").write_text(buffer.getvalue(), encoding="utf-8")
    return out
