"""The upper-limb template: the seed's left-arm model built from its tables.

Data: ``workbench/data/upper_limb/*.csv``, transcribed from Maurel's thesis (the seed,
Appendix A.1-A.3 and B; muscle PCSA after Veeger 1991), see the header of each file and
``workbench/data/upper_limb/SOURCE.md``.  ``joint_frames.csv`` is the *hierarchical* form
(each joint's reference frame in the relative frame of the joint before it), so the template is
built as a :class:`~workbench.model.kinematics.Hierarchy` and converted to the stored
non-hierarchical model with eq. 5.3.  Each moving bone's geometric frame is its joint's relative
frame (clavicle C, scapula S, humerus H, ulna U, radius R); trunk bones (sternum, thorax, ribs,
vertebrae) are fixed in ``O0``.  All coordinates mm in ``O0``, angles degrees.

Without reconstructed bones every bone gets placeholder geometry: the convex hull of small
spheres around its joint centres and attachment points (the thorax: its ellipsoid), flagged
``placeholder``.  :func:`bind_meshes` swaps in reconstructed surfaces and snaps every attachment
to the nearest surface patch.

Wrapping surfaces (:func:`wrap_surfaces`): the seed's action lines are straight, so several elbow
muscles' moment arms change sign inside the elbow's range; cylinders about the elbow's hinge axis
keep them on the anatomical side of the joint, and a sphere for the humeral head keeps the deltoid
heads out of it (placement documented in :func:`_elbow_cylinders` and :func:`_humeral_head`).
"""

from __future__ import annotations

import csv
import io
from importlib import resources
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.entities import Model, check_integrity
from workbench.model.geometry import attachment_centroid, closest_point_of_lines, cylinder_inertia, frame_from_axis, surface_patch

#: joint -> (reference bone, moving bone); the frames table names a joint's relative frame by
#: the joint (SC, AC, ...) or by the bone frame letter (H humerus, U ulna).
JOINT_BONES = {
    "SC": ("sternum", "clavicle"),
    "AC": ("clavicle", "scapula"),
    "GH": ("scapula", "humerus"),
    "UH": ("humerus", "ulna"),
    "UR": ("ulna", "radius"),
    "ST": ("thorax", "scapula"),
}
FRAME_NAMES = {"O0": None, "SC": "SC", "AC": "AC", "H": "GH", "U": "UH"}
KINDS = {"O": "origin", "I": "insertion", "G": "guide"}
PLACEHOLDER_SPHERE_MM = 5.0
#: Longest placeholder edge (mm): hull faces are split so brushing attachments on a placeholder
#: selects patches of about this size, not hull slivers tens of millimetres long.
PLACEHOLDER_EDGE_MM = 5.0


def read_table(name: str) -> list[dict]:
    """Rows of a packaged table (``#`` header comments skipped)."""
    text = resources.files("workbench").joinpath("data", "upper_limb", name).read_text(encoding="utf-8")
    return list(csv.DictReader(io.StringIO("".join(line for line in text.splitlines(True) if not line.startswith("#")))))


def table_frames() -> dict[str, tuple[str, np.ndarray]]:
    """``frame -> (in_frame, 4 x 4)`` from ``joint_frames.csv`` exactly as typed (mm)."""
    out = {}
    for row in read_table("joint_frames.csv"):
        matrix = np.eye(4)
        matrix[:3] = np.array([float(row[f"m{i}{j}"]) for i in range(1, 4) for j in range(1, 5)]).reshape(3, 4)
        out[row["frame"]] = (row["in_frame"], matrix)
    return out


# ----------------------------------------------------------------------------------------------
# joints
# ----------------------------------------------------------------------------------------------
def _joints() -> list[dict]:
    limits: dict[str, list[dict]] = {}
    for row in read_table("joint_limits.csv"):
        limits.setdefault(row["joint"], []).append(row)
    axes = {row["parameter"]: float(row["value_mm"]) for row in read_table("thorax_ellipsoid.csv")}
    joints = []
    for name, (reference, moving) in JOINT_BONES.items():
        rows = limits[name]
        kind = rows[0]["type"]
        joint = {"name": name, "type": kind, "side": "left", "reference_bone": reference, "moving_bone": moving}
        parameters = [{"name": r["parameter"], "min": float(r["min_deg"]), "max": float(r["max_deg"]), "rest": float(r["rest_deg"])} for r in rows]
        if kind == "ellipsoid":
            joint["ellipsoid"] = {"semi_axes_mm": [axes["a"], axes["b"], axes["c"]], "longitude": parameters[0], "latitude": parameters[1]}
        else:
            by_axis = {r["axis"]: p for r, p in zip(rows, parameters)}
            fixed = {"Z": "theta", "X": "phi", "Y": "psi"}
            joint["rotation"] = [by_axis.get(axis, {"name": f"{fixed[axis]}_{name.lower()}"}) for axis in ("Z", "X", "Y")]
            joint["translation"] = [{"name": f"{c}_{name.lower()}"} for c in "xyz"]
        joints.append(joint)
    return joints


def _hierarchy(frames) -> tuple[kin.Hierarchy, dict]:
    """The hierarchical form straight from the frames table (rotations snapped to SO(3))."""
    snapped = {name: kin.nearest_rigid(matrix) for name, (_, matrix) in frames.items()}
    deviation = {name: round(float(np.abs(snapped[name] - matrix).max()), 6) for name, (_, matrix) in frames.items()}
    father_of = {moving: joint for joint, (_, moving) in JOINT_BONES.items() if joint != "ST"}
    for joint, (reference, _) in JOINT_BONES.items():
        table_father = FRAME_NAMES[frames[joint if joint != "ST" else "T"][0]]
        if table_father != father_of.get(reference):
            raise WorkbenchError(f"joint_frames.csv: the reference frame of {joint} is not given in the father frame of {reference}")
    bones = {name: np.eye(4) for name in _bone_names()}
    joints = {name: snapped[name] for name in JOINT_BONES if name != "ST"}
    contacts = {"ST": (snapped["T"], snapped["ST"])}
    return kin.Hierarchy(joints, bones, contacts), deviation


def _bone_names() -> list[str]:
    names = {bone for pair in JOINT_BONES.values() for bone in pair}
    names |= {row["bone"] for row in read_table("action_lines.csv")}
    return sorted(names)


# ----------------------------------------------------------------------------------------------
# muscles
# ----------------------------------------------------------------------------------------------
def _attachment_name(row) -> str:
    if row["shared"] == "yes":
        return f"{row['muscle']}.insertion"
    kind = KINDS[row["kind"]]
    return f"{row['action_line']}.{kind}{row['order'] if kind == 'guide' else ''}"


def _muscles(bone_frames: dict[str, np.ndarray]) -> tuple[list, list, list]:
    attachments: dict[str, dict] = {}
    lines: dict[str, dict] = {}
    muscles: dict[str, dict] = {}
    for row in sorted(read_table("action_lines.csv"), key=lambda r: (r["muscle"], r["action_line"], int(r["order"]))):
        name = _attachment_name(row)
        point = np.array([float(row[k]) for k in ("x_mm", "y_mm", "z_mm")])
        local = (kin.inverse(bone_frames[row["bone"]]) @ np.append(point, 1.0))[:3]
        attachments.setdefault(name, {"name": name, "bone": row["bone"], "kind": KINDS[row["kind"]], "centroid": local.tolist()})
        line = lines.setdefault(row["action_line"], {"name": row["action_line"], "attachments": [], "pcsa_cm2": float(row["pcsa_cm2"])})
        line["attachments"].append(name)
        muscle = muscles.setdefault(row["muscle"], {"name": row["muscle"], "action_lines": []})
        if row["action_line"] not in muscle["action_lines"]:
            muscle["action_lines"].append(row["action_line"])
    return list(attachments.values()), list(lines.values()), list(muscles.values())


# ----------------------------------------------------------------------------------------------
# rigid bodies (seed App. A.3, Table 1)
# ----------------------------------------------------------------------------------------------
def _rigid_bodies(model: Model, frames) -> dict[str, dict]:
    """Cylinders of the humerus, ulna and radius in each bone's geometric frame.

    The ulna's inertial frame is the table's UI; the humerus and radius frames are not given in
    the seed, so their cylinders are laid along the bone: the humerus from the GH centre towards
    the UH centre, the radius (the hand-forearm cylinder's share) from the humero-radial centre
    -- where the UH and UR hinge axes meet -- along the UR axis to the hand; centre of mass at
    half the height (eq. A.3.7).
    """
    posture = kin.forward_kinematics(model)
    gh = posture.relative["GH"][:3, 3]
    uh, ur = posture.reference["UH"], posture.reference["UR"]
    hr = closest_point_of_lines(uh[:3, 3], uh[:3, 2], ur[:3, 3], ur[:3, 2])
    rows = {row["attached_bone"]: row for row in read_table("rigid_bodies.csv") if row["attached_bone"]}
    down_humerus = (uh[:3, 3] - gh) / np.linalg.norm(uh[:3, 3] - gh)
    along = {
        "humerus": (gh, down_humerus),
        "radius": (hr, ur[:3, 2]),
    }
    bodies = {}
    for bone, row in rows.items():
        mass, height, radius = float(row["mass_kg"]), float(row["height_cm"]) * 10, float(row["radius_cm"]) * 10
        if bone in along:
            start, axis = along[bone]
            global_frame = frame_from_axis(start + 0.5 * height * axis, axis)
            inertial = kin.inverse(posture.bones[bone]) @ global_frame
        else:  # the ulna: the table's inertial frame UI
            inertial = kin.nearest_rigid(frames["UI"][1])
        # the two halves of the hand-forearm cylinder are the rows with the same cylinder
        shared = [b for b, r in rows.items() if b != bone and (r["height_cm"], r["radius_cm"]) == (row["height_cm"], row["radius_cm"])]
        bodies[bone] = {
            "mass_kg": mass,
            "inertia_kg_mm2": cylinder_inertia(mass, radius, height).tolist(),
            "inertial_frame": inertial.tolist(),
            "cylinder": {"radius_mm": radius, "height_mm": height},
            "shared_with": shared,
        }
    return bodies


# ----------------------------------------------------------------------------------------------
# wrapping surfaces
# ----------------------------------------------------------------------------------------------
#: The elbow's wrapping cylinders: (name, quadrant, description, action lines).  Both lie about
#: the UH hinge axis, on the humerus: the flexors pass in front of the distal humerus, the
#: extensors behind it (x of the UH frame is Z_H, the normal to the humeral front plane, forwards).
ELBOW_WRAPS = (
    ("elbow_anterior", "+x", "elbow flexors over the front of the trochlea and capitulum (UH hinge axis)",
     ("brachialis", "brachioradialis", "pronator_teres", "biceps_long_head", "biceps_short_head")),
    ("elbow_posterior", "-x", "elbow extensors over the back of the trochlea and capitulum (UH hinge axis)",
     ("triceps_long_head", "triceps_lateral_head", "triceps_short_head")),
)
#: Turn (degrees) of each elbow cylinder's active side from straight in front of (behind) the
#: hinge towards the shoulder; see :func:`_elbow_cylinders`.
ELBOW_SIDE_TURN_DEG = 45.0


def _elbow_cylinders(model: Model) -> list[dict]:
    """The two elbow cylinders, in the humerus's geometric frame.

    Axis: the UH hinge axis (z of the joint's reference frame).  Radius: half the distance from
    the ulno-humeral centre O_UH (trochlea) to the humero-radial centre O_HR (capitulum, where
    the UH and UR axes meet) -- trochlea and capitulum sit side by side on the axis, each about as
    wide as round (9.7 mm here; the adult capitulum's radius of curvature is about 10 mm).  Span
    along the axis: the distal humerus from the medial epicondyle (the pronator teres origin) to
    the lateral rim of the capitulum (O_HR + radius); centred on that span.

    Active side (OpenSim's quadrant, a half-space bounded by a plane through the axis): a flexor
    runs in front of the hinge when the elbow is straight and above it (on the humerus's side)
    when the elbow is fully bent, and its humeral origin lies up the shaft; an extensor likewise
    behind the hinge and up the shaft.  So each cylinder's active half faces the front (back) of
    the joint turned by :data:`ELBOW_SIDE_TURN_DEG` towards the shoulder (-y of the UH frame):
    the humeral origins and guides (along the shaft) lie inside it, and a line wraps exactly when
    it would cross to the other side of the hinge.
    """
    posture = kin.forward_kinematics(model)
    uh, ur = posture.reference["UH"], posture.reference["UR"]
    to_uh = kin.inverse(uh)
    hr = (to_uh @ np.append(closest_point_of_lines(uh[:3, 3], uh[:3, 2], ur[:3, 3], ur[:3, 2]), 1.0))[2]
    radius = abs(hr) / 2
    medial = model.attachment("pronator_teres.origin")
    medial_z = (to_uh @ posture.bones[medial.bone] @ np.append(medial.centroid, 1.0))[2]
    ends = sorted((medial_z, hr + np.sign(hr - medial_z) * radius))
    surfaces = []
    for name, quadrant, description, _ in ELBOW_WRAPS:
        turn = -ELBOW_SIDE_TURN_DEG if quadrant == "+x" else ELBOW_SIDE_TURN_DEG  # towards -y either way
        frame = np.asarray(model.joint("UH").reference_frame) @ kin.homogeneous(
            kin.euler_to_matrix(turn, 0.0, 0.0, side="left"), [0.0, 0.0, (ends[0] + ends[1]) / 2])
        surfaces.append({"name": name, "bone": "humerus", "type": "cylinder", "frame": frame.tolist(), "radius_mm": radius,
                         "length_mm": ends[1] - ends[0], "quadrant": quadrant, "description": description})
    return surfaces


#: The deltoid heads, which wrap over the humeral head.
DELTOID_HEADS = ("deltoideus_anterior", "deltoideus_lateral", "deltoideus_posterior")
#: the rotator-cuff lines, whose humeral attachments rim the articular head
ROTATOR_CUFF = ("supraspinatus", "infraspinatus", "subscapularis", "teres_minor")


def _humeral_head(model: Model) -> dict:
    """The humeral head, a sphere on the humerus under the deltoid heads.

    Centre: the GH centre (origin of the joint's relative frame H, the centre of the head the
    joint turns about).  Radius: the distance from it to the nearest humeral attachment of the
    rotator cuff, which inserts on the tubercles at the margin of the articular head (24.0 mm
    here; the adult head's radius of curvature is 22-25 mm).  A sphere and not a cylinder: the
    deltoid crosses the head in every direction the ball-and-socket joint turns, and a cylinder
    bends a path only in the planes normal to its axis (tried: with one cylinder per deltoid head,
    the great circle of each at rest, the anterior deltoid's clavicular origin moves so far along
    its axis in extension and rotation that the path passes the cylinder's end, enters the head
    and jumps where the wrap stops).
    """
    centre = np.asarray(model.joint("GH").relative_frame)
    cuff = [model.attachment(name) for line in ROTATOR_CUFF for name in model.action_line(line).attachments]
    radius = min(float(np.linalg.norm(np.asarray(a.centroid) - centre[:3, 3])) for a in cuff if a.bone == "humerus")
    return {"name": "humeral_head", "bone": "humerus", "type": "sphere", "frame": centre.tolist(), "radius_mm": radius,
            "description": "humeral head under the deltoid heads (GH centre)"}


def wrap_surfaces(model: Model) -> tuple[list[dict], dict[str, list[str]]]:
    """The template's wrapping surfaces and, per action line, the surfaces it wraps over."""
    surfaces = _elbow_cylinders(model) + [_humeral_head(model)]
    lines: dict[str, list[str]] = {line: ["humeral_head"] for line in DELTOID_HEADS}
    for name, _, _, over in ELBOW_WRAPS:
        for line in over:
            lines.setdefault(line, []).append(name)
    return surfaces, lines


# ----------------------------------------------------------------------------------------------
# placeholder geometry
# ----------------------------------------------------------------------------------------------
def sinus_cones(model: Model) -> dict[str, dict]:
    """``{joint: cone document}`` for the joints of ``joint_sinus_cones.csv`` (seed Table 7.1)
    on ``model``'s side; see :mod:`workbench.model.cones` for how a row becomes a cone."""
    from workbench.model.cones import cone_from_table

    joints = {joint.name: joint for joint in model.joints}
    found = {}
    for row in read_table("joint_sinus_cones.csv"):
        joint = joints.get(row["joint"])
        if joint is not None and joint.side == row["side"]:
            found[joint.name] = cone_from_table(model, joint, row).model_dump(mode="json")
    return found


def placeholder_meshes(model: Model) -> dict[str, object]:
    """Stand-in bone surfaces in each bone's geometric frame (mm): the hull of 5 mm spheres
    around the joint centres and attachment points on the bone, split to edges of at most 5 mm;
    the thorax is its ellipsoid."""
    import trimesh

    posture = kin.forward_kinematics(model)
    points: dict[str, list] = {b.name: [] for b in model.bones}
    for joint in model.joints:
        points[joint.reference_bone].append(posture.reference[joint.name][:3, 3])
        points[joint.moving_bone].append(posture.relative[joint.name][:3, 3])
    for attachment in model.attachments:
        points[attachment.bone].append((posture.bones[attachment.bone] @ np.append(attachment.centroid, 1.0))[:3])
    meshes = {}
    for bone in model.bones:
        to_local = kin.inverse(posture.bones[bone.name])
        if bone.name == "thorax":
            st = model.joint("ST")
            sphere = trimesh.creation.icosphere(subdivisions=3)
            sphere.apply_scale(st.ellipsoid.semi_axes_mm)
            sphere = _split(sphere)
            sphere.apply_transform(to_local @ posture.reference["ST"])
            meshes[bone.name] = sphere
            continue
        balls = [trimesh.creation.icosphere(subdivisions=1, radius=PLACEHOLDER_SPHERE_MM).vertices + p for p in points[bone.name]]
        hull = trimesh.convex.convex_hull(np.vstack(balls))
        hull = _split(hull)
        hull.apply_transform(to_local)
        meshes[bone.name] = hull
    return meshes


def _split(mesh):
    import trimesh

    return trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=PLACEHOLDER_EDGE_MM))


def mesh_file(bone: str) -> str:
    return f"meshes/{bone}.ply"


# ----------------------------------------------------------------------------------------------
# the template
# ----------------------------------------------------------------------------------------------
def upper_limb() -> tuple[Model, dict]:
    """The seed's left upper-limb model and its placeholder meshes (file name -> mesh)."""
    frames = table_frames()
    hierarchy, deviation = _hierarchy(frames)
    names = _bone_names()
    skeleton = Model.model_validate({"name": "upper-limb (Visible Human male, left arm)", "bones": [{"name": n} for n in names], "joints": _joints()})
    skeleton = kin.from_hierarchical(hierarchy, skeleton)
    bone_frames = {b.name: np.asarray(b.frame) for b in skeleton.bones}
    attachments, lines, muscles = _muscles(bone_frames)
    bodies = _rigid_bodies(skeleton, frames)
    document = skeleton.to_json() | {"attachments": attachments, "action_lines": lines, "muscles": muscles}
    document["source"] = {
        "template": "upper-limb",
        "data": "workbench/data/upper_limb (Maurel 1999 thesis, App. A.1-A.3, B; PCSA after Veeger 1991)",
        "frames_snapped_to_rotation_max_change": deviation,
    }
    for bone in document["bones"]:
        bone.update(mesh=mesh_file(bone["name"]), placeholder=True, rigid_body=bodies.get(bone["name"]))
    surfaces, wrapped = wrap_surfaces(Model.model_validate(document))
    document["wrap_surfaces"] = surfaces
    for line in document["action_lines"]:
        line["wrap_surfaces"] = wrapped.get(line["name"], [])
    cones = sinus_cones(Model.model_validate(document))
    for joint in document["joints"]:
        joint["cone"] = cones.get(joint["name"])
    model = Model.model_validate(document)
    check_integrity(model)
    meshes = placeholder_meshes(model)
    return model, {mesh_file(name): mesh for name, mesh in meshes.items()}


def bind_meshes(model: Model, meshes: dict[str, object], *, patch_radius_mm: float = 2.0) -> tuple[Model, dict, dict]:
    """Replace bone geometry by reconstructed surfaces and snap attachments onto them.

    ``meshes`` maps labels to surfaces in ``O0`` (mm) at the assembly posture (as ``workbench
    reconstruct`` writes them); labels that name no bone (skin, muscles) are left out.  Each is moved into its bone's geometric frame; every
    attachment of a bound bone becomes the surface patch nearest its centroid (triangles within
    ``patch_radius_mm`` of the closest surface point) with that patch's area-weighted centroid.
    Returns the new model, the mesh files to write and each moved attachment's snap distance (mm).
    """
    if not set(meshes) & {b.name for b in model.bones}:
        raise WorkbenchError(f"none of the surfaces ({', '.join(sorted(meshes))}) is named after a bone of the model "
                             f"({', '.join(b.name for b in model.bones)})")
    bones, files, snapped = [], {}, {}
    local_meshes = {}
    for bone in model.bones:
        if bone.name not in meshes:
            bones.append(bone)
            continue
        mesh = meshes[bone.name].copy()
        mesh.apply_transform(kin.inverse(bone.frame))
        local_meshes[bone.name] = mesh
        files[mesh_file(bone.name)] = mesh
        bones.append(bone.model_copy(update={"mesh": mesh_file(bone.name), "placeholder": False}))
    attachments = []
    for attachment in model.attachments:
        mesh = local_meshes.get(attachment.bone)
        if mesh is None:
            attachments.append(attachment)
            continue
        triangles, distance = surface_patch(mesh, attachment.centroid, radius_mm=patch_radius_mm)
        snapped[attachment.name] = distance
        attachments.append(attachment.model_copy(update={"triangles": triangles.tolist(), "centroid": attachment_centroid(mesh, triangles).tolist()}))
    return model.model_copy(update={"bones": bones, "attachments": attachments}), files, snapped


def read_bone_meshes(folder: str | Path) -> dict[str, object]:
    """The bone meshes of a surfaces folder (``workbench reconstruct`` output, labels from its
    ``report.json``) or of a plain folder of ``<bone>.ply|stl|obj|off`` files."""
    from workbench.surfaces.mesh import read_mesh
    from workbench.surfaces.reconstruct import read_surfaces

    return {label: read_mesh(path) for label, path in read_surfaces(folder).items()}
