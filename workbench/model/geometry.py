"""Geometry on bone meshes shared by the template and the annotation plugins: attachment
centroids from triangle selections, snapping a point to the nearest surface patch, the first
surface a ray meets (picking), frames from an axis, cylinder inertia, and drawings of solids
placed in a frame (the inertia ellipsoid of a rigid body, cylinders and spheres).

Meshes are :class:`trimesh.Trimesh` with vertices ``(x, y, z)`` in mm (in whatever frame the
caller uses; results are in the same frame).  Closest points and ray-triangle intersections come
from trimesh.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import WorkbenchError


def attachment_centroid(mesh, triangles) -> np.ndarray:
    """Area-weighted centroid (mm, mesh frame) of the selected triangles (face indices)."""
    triangles = np.asarray(triangles, dtype=np.int64)
    if triangles.size == 0:
        raise WorkbenchError("an attachment needs at least one triangle")
    if triangles.min() < 0 or triangles.max() >= len(mesh.faces):
        raise WorkbenchError(f"triangle index out of range (the mesh has {len(mesh.faces)} triangles)")
    areas = mesh.area_faces[triangles]
    if areas.sum() <= 0:
        raise WorkbenchError("the selected triangles have no area")
    return (mesh.triangles_center[triangles] * areas[:, None]).sum(axis=0) / areas.sum()


def surface_patch(mesh, point, *, radius_mm: float = 2.0) -> tuple[np.ndarray, float]:
    """Triangles of the surface patch nearest ``point`` (mm, mesh frame) and the distance to it.

    The patch is every triangle whose centre lies within ``radius_mm`` of the closest surface
    point, and at least the triangle containing that point.
    """
    import trimesh

    closest, distance, face = trimesh.proximity.closest_point(mesh, np.asarray(point, float).reshape(1, 3))
    near = np.flatnonzero(np.linalg.norm(mesh.triangles_center - closest[0], axis=1) <= radius_mm)
    return np.union1d(near, face[:1]).astype(int), float(distance[0])


def ray_hit(mesh, origin, direction) -> tuple[np.ndarray, int, float] | None:
    """The first point where the ray ``origin + t * direction`` (``t >= 0``; mm, mesh frame)
    meets ``mesh``: ``(point, face, t)`` with ``t`` in units of ``|direction|``, or ``None`` when
    it misses.  trimesh's ray-triangle intersection (an r-tree of the triangles, built on first
    use and kept on the mesh)."""
    origin = np.asarray(origin, float).reshape(1, 3)
    direction = np.asarray(direction, float).reshape(1, 3)
    points, _, faces = mesh.ray.intersects_location(origin, direction, multiple_hits=True)
    if not len(points):
        return None
    t = (points - origin) @ direction[0] / float(direction[0] @ direction[0])
    ahead = np.flatnonzero(t >= 0)
    if not len(ahead):
        return None
    first = ahead[np.argmin(t[ahead])]
    return points[first], int(faces[first]), float(t[first])


def frame_from_axis(origin, z_axis, x_hint=(1.0, 0.0, 0.0)) -> np.ndarray:
    """A direct frame (4 x 4, mm) at ``origin`` with z along ``z_axis`` and x as close to
    ``x_hint`` as orthogonality allows."""
    z = np.asarray(z_axis, float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x_hint, float) - np.dot(x_hint, z) * z
    if np.linalg.norm(x) < 1e-9:  # hint parallel to the axis: any perpendicular will do
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    frame = np.eye(4)
    frame[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    frame[:3, 3] = origin
    return frame


def cylinder_inertia(mass_kg: float, radius_mm: float, height_mm: float) -> np.ndarray:
    """Inertia (kg mm^2) of a homogeneous cylinder about its centre, axis z (seed eq. A.3.8):
    ``I_x = I_y = m (r^2/4 + h^2/12)``, ``I_z = m r^2 / 2``."""
    transverse = mass_kg * (radius_mm**2 / 4 + height_mm**2 / 12)
    return np.diag([transverse, transverse, mass_kg * radius_mm**2 / 2])


def equivalent_ellipsoid(mass_kg: float, inertia_kg_mm2) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes (mm) and axes of the homogeneous solid ellipsoid with the mass and the inertia
    about its centre of a rigid body (its *inertia ellipsoid*, as drawn by biomechanics tools).

    An ellipsoid of semi-axes ``a, b, c`` along x, y, z has ``I_x = m (b^2 + c^2) / 5`` etc., so
    the principal moments ``I_x, I_y, I_z`` of the body give
    ``a = sqrt(5 / (2 m) (I_y + I_z - I_x))``, ``b = sqrt(5 / (2 m) (I_z + I_x - I_y))``,
    ``c = sqrt(5 / (2 m) (I_x + I_y - I_z))``.

    Parameters
    ----------
    mass_kg : float
        Mass (kg), positive.
    inertia_kg_mm2 : (3, 3) array
        Inertia (kg mm^2) about the centre of mass, in the body's inertial frame.

    Returns
    -------
    semi_axes : (3,) array
        Semi-axes (mm) along the principal axes, in the order of ``axes``' columns (ascending
        principal moment, so descending semi-axis).
    axes : (3, 3) array
        Principal axes as columns (a rotation, determinant +1), in the inertial frame.
    """
    if not mass_kg > 0:
        raise WorkbenchError(f"an inertia ellipsoid needs a positive mass, got {mass_kg!r} kg")
    moments, axes = np.linalg.eigh(np.asarray(inertia_kg_mm2, float))
    squared = 5.0 / (2.0 * mass_kg) * (moments.sum() - 2.0 * moments)
    if squared.min() < -1e-9 * max(1.0, abs(moments).max() / mass_kg):
        raise WorkbenchError(f"principal moments {np.round(moments, 6).tolist()} kg mm^2 break the triangle inequality: no body has this inertia")
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    return np.sqrt(np.clip(squared, 0.0, None)), axes


def inertia_ellipsoid(mass_kg: float, inertia_kg_mm2, frame, *, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Drawing of the :func:`equivalent_ellipsoid` of a rigid body: vertices ``(n, 3)``
    ``(x, y, z)`` mm in the parent of ``frame`` and triangles ``(m, 3)``.

    ``frame`` (4 x 4, mm) is the inertial frame -- its origin the centre of mass, the axes those
    ``inertia_kg_mm2`` (kg mm^2, about the centre of mass) is written in -- in, e.g., the bone's
    geometric frame; the ellipsoid is an icosphere of ``subdivisions`` scaled along the
    principal axes."""
    semi_axes, axes = equivalent_ellipsoid(mass_kg, inertia_kg_mm2)
    local = np.eye(4)
    local[:3, :3] = axes * semi_axes  # the unit sphere onto the ellipsoid, principal axes in the inertial frame
    return _unit_solid("sphere", np.asarray(frame, float) @ local, subdivisions=subdivisions)


def cylinder_surface(radius_mm: float, height_mm: float, frame, *, sections: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """Drawing of a closed cylinder of ``radius_mm`` and ``height_mm`` along the z axis of
    ``frame`` (4 x 4, mm), centred at its origin: vertices ``(x, y, z)`` mm in the parent of
    ``frame`` and triangles."""
    return _unit_solid("cylinder", np.asarray(frame, float) @ np.diag([radius_mm, radius_mm, height_mm, 1.0]), sections=sections)


def sphere_surface(radius_mm: float, frame, *, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Drawing of a sphere of ``radius_mm`` centred at the origin of ``frame`` (4 x 4, mm):
    vertices ``(x, y, z)`` mm in the parent of ``frame`` and triangles."""
    return _unit_solid("sphere", np.asarray(frame, float) @ np.diag([radius_mm, radius_mm, radius_mm, 1.0]), subdivisions=subdivisions)


def ellipsoid_surface(semi_axes_mm, frame, *, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Drawing of an ellipsoid of ``semi_axes_mm`` (mm, along the x, y, z axes of ``frame``, 4 x 4
    mm) centred at its origin: ``(vertices (x, y, z) mm, faces)``."""
    return _unit_solid("sphere", np.asarray(frame, float) @ np.diag([*np.asarray(semi_axes_mm, float), 1.0]), subdivisions=subdivisions)


def _unit_solid(kind: str, transform, **options) -> tuple[np.ndarray, np.ndarray]:
    """The unit sphere (radius 1) or unit cylinder (radius 1, height 1, about z) mapped by the
    affine 4 x 4 ``transform``."""
    import trimesh

    mesh = trimesh.creation.icosphere(**options) if kind == "sphere" else trimesh.creation.cylinder(radius=1.0, height=1.0, **options)
    vertices = np.asarray(mesh.vertices, float) @ transform[:3, :3].T + transform[:3, 3]
    return vertices, np.asarray(mesh.faces)


def filled_mesh_body(mesh, density_kg_m3: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass (mm) and inertia about it (kg mm^2, the mesh's axes) of the
    closed ``mesh`` (mm) filled homogeneously at ``density_kg_m3`` (trimesh's mass properties)."""
    if not mesh.is_volume:
        raise WorkbenchError("the mesh is not a closed volume, so it cannot be filled")
    filled = mesh.copy()
    filled.density = density_kg_m3 * 1e-9  # kg/mm^3: the mesh is in mm
    return float(filled.mass), np.asarray(filled.center_mass, float), np.asarray(filled.moment_inertia, float)


def closest_point_of_lines(point_a, direction_a, point_b, direction_b) -> np.ndarray:
    """Midpoint of the shortest segment between two lines (mm): where two hinge axes meet."""
    da, db = np.asarray(direction_a, float), np.asarray(direction_b, float)
    pa, pb = np.asarray(point_a, float), np.asarray(point_b, float)
    matrix = np.array([[da @ da, -da @ db], [da @ db, -db @ db]])
    if abs(np.linalg.det(matrix)) < 1e-12:
        raise WorkbenchError("the two axes are parallel; they have no closest point")
    s, t = np.linalg.solve(matrix, [(pb - pa) @ da, (pb - pa) @ db])
    return 0.5 * (pa + s * da + pb + t * db)


def fit_cylinder_axis(points) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Least-squares cylinder through surface points (mm): ``(point_on_axis, unit_direction,
    radius_mm, rms_mm)``.

    scipy's ``least_squares`` minimises each point's distance to the axis minus the radius,
    started from each principal direction of the points (a short wide patch such as a trochlea
    has its axis along the *largest* spread, a long shaft too, a flat one along the smallest);
    the best of the three fits wins.  No library fits a cylinder to a partial surface patch.
    """
    from scipy.optimize import least_squares

    points = np.asarray(points, float).reshape(-1, 3)
    centre = points.mean(axis=0)
    _, _, axes = np.linalg.svd(points - centre, full_matrices=False)
    best = None
    for k in range(3):
        d0, e1, e2 = axes[k], axes[(k + 1) % 3], axes[(k + 2) % 3]

        def residuals(x, d0=d0, e1=e1, e2=e2):
            direction = d0 + x[0] * e1 + x[1] * e2
            direction = direction / np.linalg.norm(direction)
            offset = points - (centre + x[2] * e1 + x[3] * e2)
            return np.linalg.norm(np.cross(offset, direction), axis=1) - x[4]

        start_radius = float(np.linalg.norm(np.cross(points - centre, d0), axis=1).mean())
        fit = least_squares(residuals, [0.0, 0.0, 0.0, 0.0, start_radius])
        rms = float(np.sqrt(np.mean(fit.fun**2)))
        if best is None or rms < best[3]:
            direction = d0 + fit.x[0] * e1 + fit.x[1] * e2
            best = (centre + fit.x[2] * e1 + fit.x[3] * e2, direction / np.linalg.norm(direction), abs(float(fit.x[4])), rms)
    return best


def centre_on_axis(frame, points) -> tuple[np.ndarray, float]:
    """Lay ``frame``'s z axis along the axis of the cylinder fitted to ``points`` (mm, e.g. the
    trochlea), keeping z's sense, the origin moved onto that axis nearest the old origin; x as
    close to the old x as orthogonality allows.  Returns the frame and the cylinder radius."""
    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) < 6:
        raise WorkbenchError(f"an axis fit needs at least 6 points, got {len(points)}")
    centre, axis, radius, _ = fit_cylinder_axis(points)
    frame = np.asarray(frame, float)
    axis = axis * (1.0 if axis @ frame[:3, 2] >= 0 else -1.0)
    origin = centre + ((frame[:3, 3] - centre) @ axis) * axis
    return frame_from_axis(origin, axis, frame[:3, 0]), radius
