"""Joints plugin: create ball-and-socket, hinge and ellipsoid joints and place their frames.

Headless API of the topological modeler's joint tool (seed §5.2.2).  Frames are 4 x 4
homogeneous matrices (column vectors, translations in mm) in the absolute frame ``O0`` at the
model's assembly posture; angles are degrees.  A new joint's frames are placed in ``O0`` (the
reference frame on the reference bone, the relative frame on the moving bone -- "blue" and
"pink" in the seed), converted to each bone's geometric frame, and its rest values are read off
the assembly ("the resting state of the skeleton was automatically derived from the skeleton
assembly").  Frame helpers: move a frame onto a surface point (z along the surface normal), turn
it about one of its axes, permute its axes, align it with another frame, centre it on a
sphere (trimesh's n-sphere fit) or a cylinder axis (scipy least squares, see
:func:`workbench.model.geometry.fit_cylinder_axis`) fitted to surface points.

Steps (entry point ``workbench_joints:STEPS``): ``joints.create``, ``joints.limits``.
"""

from __future__ import annotations

from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from workbench.errors import WorkbenchError
from workbench.model.geometry import centre_on_axis  # noqa: F401  (moved into the model geometry; still importable here)
from workbench.model.geometry import frame_from_axis
from workbench.model import kinematics as kin
from workbench.model.editing import MODEL_ARTEFACT, run_model_edit, with_entity
from workbench.model.entities import Joint, Model
from workbench.plugins import FunctionStep

__version__ = "0.1.0"
_AXES = {"x": 0, "y": 1, "z": 2}


# ----------------------------------------------------------------------------------------------
# frame helpers (O0, mm)
# ----------------------------------------------------------------------------------------------
def permute_axes(frame, order: str) -> np.ndarray:
    """The frame with its axes rearranged: ``order`` names the old axis that becomes the new x,
    y and z, each optionally negated, e.g. ``"yzx"`` or ``"-x,z,y"``; the result must be direct.
    """
    tokens = _split_axes(order.replace(",", "").replace(" ", ""))
    if len(tokens) != 3 or sorted(t.lstrip("-") for t in tokens) != ["x", "y", "z"]:
        raise WorkbenchError(f"axis order {order!r} must name x, y and z once each (e.g. 'yzx' or '-x,z,y')")
    frame = np.asarray(frame, float)
    columns = [(-1 if t.startswith("-") else 1) * frame[:3, _AXES[t.lstrip("-")]] for t in tokens]
    rotation = np.column_stack(columns)
    if np.linalg.det(rotation) < 0:
        raise WorkbenchError(f"axis order {order!r} gives an indirect (left-handed) frame; negate one axis")
    return kin.homogeneous(rotation, frame[:3, 3])


def _split_axes(order: str) -> list[str]:
    tokens, sign = [], ""
    for char in order:
        if char == "-":
            sign = "-"
        else:
            tokens.append(sign + char.lower())
            sign = ""
    return tokens


def align_to(frame, target) -> np.ndarray:
    """``frame``'s origin with ``target``'s axes (the seed's "alignment with another frame")."""
    return kin.homogeneous(np.asarray(target, float)[:3, :3], np.asarray(frame, float)[:3, 3])


def centre_on_sphere(frame, points) -> tuple[np.ndarray, float]:
    """Move ``frame``'s origin to the centre of the sphere fitted to ``points`` (mm, e.g. the
    vertices of a selected humeral head); returns the frame and the sphere radius (mm)."""
    import trimesh

    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) < 4:
        raise WorkbenchError(f"a sphere fit needs at least 4 points, got {len(points)}")
    centre, radius, _ = trimesh.nsphere.fit_nsphere(points)
    return kin.homogeneous(np.asarray(frame, float)[:3, :3], centre), float(radius)


def rotate_frame(frame, axis: str, degrees: float) -> np.ndarray:
    """``frame`` turned by ``degrees`` (right hand) about its own ``axis`` (``"x"``, ``"y"`` or
    ``"z"``) through its origin: ``R' = R @ R_axis(degrees)``, still direct and orthonormal."""
    from scipy.spatial.transform import Rotation

    if axis not in _AXES:
        raise WorkbenchError(f"rotation axis must be x, y or z, not {axis!r}")
    frame = np.asarray(frame, float)
    turn = Rotation.from_rotvec(np.radians(degrees) * np.eye(3)[_AXES[axis]]).as_matrix()
    return kin.homogeneous(frame[:3, :3] @ turn, frame[:3, 3])


def frame_on_surface(frame, point, normal=None) -> np.ndarray:
    """``frame`` moved to the surface ``point`` (mm); with ``normal`` its z axis is laid along
    that (outward) direction, x as close to the old x as orthogonality allows."""
    frame = np.asarray(frame, float)
    if normal is None:
        return kin.homogeneous(frame[:3, :3], np.asarray(point, float))
    return frame_from_axis(np.asarray(point, float), normal, x_hint=frame[:3, 0])


# ----------------------------------------------------------------------------------------------
# joints
# ----------------------------------------------------------------------------------------------
def _parameters(names: list[str], limits: dict) -> list[dict]:
    out = []
    for name in names:
        low, high = limits.get(name, (0.0, 0.0))
        out.append({"name": name, "min": low, "max": high, "rest": min(max(0.0, low), high)})
    return out


def create_joint(
    model: Model,
    *,
    name: str,
    type: Literal["ball_and_socket", "hinge", "ellipsoid"],
    reference_bone: str,
    moving_bone: str,
    reference_frame_o0,
    relative_frame_o0=None,
    side: Literal["left", "right"] = "left",
    limits: Optional[dict[str, tuple[float, float]]] = None,
    parameter_names: Optional[list[str]] = None,
    ellipsoid_semi_axes_mm=None,
) -> Model:
    """A copy of ``model`` with a new (or replaced) joint.

    Parameters
    ----------
    reference_frame_o0, relative_frame_o0 : (4, 4) array
        The joint's reference frame (on ``reference_bone``) and relative frame (on
        ``moving_bone``) in ``O0`` (mm) at the assembly posture; relative defaults to reference.
    limits : dict
        Parameter name -> ``(min, max)`` (degrees; mm for x, y, z); unnamed parameters are fixed.
        Rest values come from the assembly and widen the limits if they fall outside.
    parameter_names : list of 3 str
        Names for theta (Z), phi (X), psi (Y); default ``theta``, ``phi``, ``psi``.  For an
        ellipsoid joint: longitude and latitude names (default ``longitude``, ``latitude``: its
        fixed Euler parameters already take ``theta``, ``phi``, ``psi``).
    ellipsoid_semi_axes_mm : 3 floats
        Ellipsoid joints only: semi-axes (mm) along the reference frame's axes.
    """
    limits = dict(limits or {})
    reference_o0 = np.asarray(reference_frame_o0, float)
    relative_o0 = reference_o0 if relative_frame_o0 is None else np.asarray(relative_frame_o0, float)
    bones = {b.name: b for b in model.bones}
    for bone in (reference_bone, moving_bone):
        if bone not in bones:
            raise WorkbenchError(f"joint {name!r}: no bone {bone!r} in the model")
    data = {
        "name": name, "type": type, "side": side, "reference_bone": reference_bone, "moving_bone": moving_bone,
        "reference_frame": (kin.inverse(bones[reference_bone].frame) @ reference_o0).tolist(),
        "relative_frame": (kin.inverse(bones[moving_bone].frame) @ relative_o0).tolist(),
    }
    if type == "ellipsoid":
        names = parameter_names or ["longitude", "latitude"]
        longitude, latitude = _parameters(names, {names[0]: (-180.0, 180.0), names[1]: (-90.0, 90.0)} | limits)
        data["ellipsoid"] = {"semi_axes_mm": list(ellipsoid_semi_axes_mm or ()), "longitude": longitude, "latitude": latitude}
    else:
        data["rotation"] = _parameters(parameter_names or ["theta", "phi", "psi"], limits)
        data["translation"] = _parameters(["x", "y", "z"], limits)
    try:
        joint = Joint.model_validate(data)
    except Exception as exc:
        raise WorkbenchError(f"joint {name!r}: {_first_error(exc)}") from None
    if not joint.closes_loop:
        joint = kin.rest_from_assembly(model, joint)
    return with_entity(model, "joints", joint)


def _first_error(exc) -> str:
    errors = getattr(exc, "errors", None)
    if callable(errors):
        error = errors()[0]
        return f"{'.'.join(map(str, error['loc']))}: {error['msg'].removeprefix('Value error, ')}"
    return str(exc)


def set_limits(model: Model, *, joint: str, parameter: str, min: float, max: float, rest: Optional[float] = None) -> Model:
    """A copy of ``model`` with one joint parameter's limits (and rest) changed (degrees / mm).

    Changing a rest value moves the assembly: the moving bones are re-posed so that the stored
    frames stay the rest posture.
    """
    data = model.to_json()
    entry = next((j for j in data["joints"] if j["name"] == joint), None)
    if entry is None:
        raise WorkbenchError(f"no joint named {joint!r}")
    groups = [entry.get("translation", []), entry.get("rotation", [])]
    if entry.get("ellipsoid"):
        groups.append([entry["ellipsoid"]["longitude"], entry["ellipsoid"]["latitude"]])
    target = next((p for group in groups for p in group if p["name"] == parameter), None)
    if target is None:
        raise WorkbenchError(f"joint {joint!r}: no parameter {parameter!r}")
    target.update(min=min, max=max, rest=target["rest"] if rest is None else rest)
    from workbench.model.entities import parse_model

    if rest is None or entry.get("ellipsoid"):
        return parse_model(data)
    posed = kin.forward_kinematics(Model.model_validate(data), check=False)
    for bone in data["bones"]:
        bone["frame"] = posed.bones[bone["name"]].tolist()
    return parse_model(data)


def sweep(model: Model, *, joint: str, parameter: str, count: int = 5) -> list[tuple[float, np.ndarray]]:
    """The moving bone's frame (``O0``) at ``count`` values across a parameter's range -- the
    headless counterpart of the seed's range-of-motion sliders."""
    target = model.joint(joint)
    spec = {p.name: p for p in target.parameters()}.get(parameter)
    if spec is None:
        raise WorkbenchError(f"joint {joint!r}: no parameter {parameter!r}")
    out = []
    for value in np.linspace(spec.min, spec.max, count):
        posture = kin.forward_kinematics(model, {joint: {parameter: float(value)}})
        out.append((float(value), posture.bones[target.moving_bone]))
    return out


# ----------------------------------------------------------------------------------------------
# steps
# ----------------------------------------------------------------------------------------------
class CreateParameters(BaseModel):
    """``joints.create``: frames in ``O0`` (4 x 4, mm), limits in degrees (mm for x, y, z)."""

    model_config = ConfigDict(extra="forbid")
    name: str
    type: Literal["ball_and_socket", "hinge", "ellipsoid"]
    reference_bone: str
    moving_bone: str
    reference_frame_o0: list[list[float]]
    relative_frame_o0: Optional[list[list[float]]] = None
    side: Literal["left", "right"] = "left"
    limits: dict[str, tuple[float, float]] = Field(default_factory=dict)
    parameter_names: Optional[list[str]] = None
    ellipsoid_semi_axes_mm: Optional[list[float]] = None


class LimitParameters(BaseModel):
    """``joints.limits``: one parameter's min / max / rest (degrees; mm for x, y, z)."""

    model_config = ConfigDict(extra="forbid")
    joint: str
    parameter: str
    min: float
    max: float
    rest: Optional[float] = None


def _create(context, parameters: CreateParameters):
    return run_model_edit(context, parameters, lambda model, _dir, p: (create_joint(model, **p.model_dump()), {}))


def _limits(context, parameters: LimitParameters):
    return run_model_edit(context, parameters, lambda model, _dir, p: (set_limits(model, **p.model_dump()), {}))


STEPS = [
    FunctionStep("joints.create", _create, CreateParameters, reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="add a ball-and-socket, hinge or ellipsoid joint from frames placed in O0; rest from the assembly"),
    FunctionStep("joints.limits", _limits, LimitParameters, reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="set a joint parameter's min/max/rest (degrees or mm)"),
]
