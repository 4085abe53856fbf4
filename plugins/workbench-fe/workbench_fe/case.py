"""Finite-element cases (``workbench.fe-case/1``, TOML): a mesh, materials per region, boundary
conditions, loads and load steps -- enough for a textbook test on any mesh.

Paths are relative to the case file; units MPa, N, mm, s; coordinates (x, y, z) mm in the
mesh's frame.  ``select`` picks nodes by ``node_set = "NAME"`` (a set stored in the mesh), by
``plane = "x"|"y"|"z"`` with ``at = "min"|"max"`` (the nodes on that face of the bounding box,
within ``tolerance_mm``), or by ``point = [x, y, z]`` (the nearest node, which must lie within
``tolerance_mm``).  ``steps = [first, last]`` on a boundary condition or load ramps it over
those load steps (1-based, inclusive) and holds it afterwards; the default ramps over all.

```toml
format = "workbench.fe-case/1"
mesh = "box.vtu"
steps = 5
duration_s = 1.0                 # time of the whole history (QLV materials); default 1 s per step
[[materials]]
model = "neo_hookean"            # mooney_rivlin | veronda_westmann | humphrey_yin
parameters = { mu = 0.01, bulk = 10.0 }
region = 1                       # optional: the mesh's cell data 'region'
[[boundary]]
select = { plane = "z", at = "min" }
fix = ["z"]                      # and/or displace = { z = 2.0 } (mm at the full load)
[[loads]]
select = { plane = "z", at = "max" }
force_N = [0.0, 0.0, 2.0]        # total dead load, spread as a uniform traction
[[loads]]
contractile_strain = -0.075      # Zajac's ζ^CE of the humphrey_yin fibres (region optional)
steps = [11, 20]
```
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from workbench.errors import WorkbenchError

from workbench_fe.volume_mesh import TetMesh, read_tet_mesh

CASE_FORMAT = "workbench.fe-case/1"
AXES = {"x": 0, "y": 1, "z": 2}


class Select(BaseModel):
    model_config = ConfigDict(extra="forbid")
    node_set: Optional[str] = None
    plane: Optional[Literal["x", "y", "z"]] = None
    at: Optional[Literal["min", "max"]] = None
    point: Optional[tuple[float, float, float]] = None
    tolerance_mm: Optional[float] = Field(None, gt=0)

    @model_validator(mode="after")
    def _one(self):
        chosen = [k for k in ("node_set", "plane", "point") if getattr(self, k) is not None]
        if len(chosen) != 1:
            raise ValueError("select needs exactly one of node_set, plane, point")
        if self.plane is not None and self.at is None:
            raise ValueError("a plane selection needs at = 'min' or 'max'")
        return self

    def describe(self) -> str:
        if self.node_set is not None:
            return f"node set {self.node_set!r}"
        if self.plane is not None:
            return f"plane {self.plane} = {self.at}"
        return f"point {list(self.point)}"


class Boundary(BaseModel):
    model_config = ConfigDict(extra="forbid")
    select: Select
    fix: list[Literal["x", "y", "z"]] = Field(default_factory=list)
    displace: dict[Literal["x", "y", "z"], float] = Field(default_factory=dict)
    steps: Optional[tuple[int, int]] = None
    name: Optional[str] = None

    @model_validator(mode="after")
    def _something(self):
        if not self.fix and not self.displace:
            raise ValueError("a boundary condition needs fix or displace")
        if set(self.fix) & set(self.displace):
            raise ValueError(f"axis {sorted(set(self.fix) & set(self.displace))[0]} is both fixed and displaced")
        return self


class LoadSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    select: Optional[Select] = None
    force_N: Optional[tuple[float, float, float]] = None
    contractile_strain: Optional[float] = Field(None, gt=-0.9, lt=0.9)
    region: Optional[int | str] = None
    steps: Optional[tuple[int, int]] = None
    name: Optional[str] = None

    @model_validator(mode="after")
    def _kind(self):
        if (self.force_N is None) == (self.contractile_strain is None):
            raise ValueError("a load needs exactly one of force_N, contractile_strain")
        if self.force_N is not None and self.select is None:
            raise ValueError("a force load needs select")
        return self


class SolverOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    tolerance: float = Field(1e-8, gt=0, lt=1)
    max_iterations: int = Field(30, ge=1, le=500)
    max_bisections: int = Field(8, ge=0, le=30)


class Case(BaseModel):
    model_config = ConfigDict(extra="forbid")
    format: Literal["workbench.fe-case/1"]
    mesh: str
    steps: int = Field(ge=1, le=10000)
    duration_s: Optional[float] = Field(None, gt=0)
    materials: list[dict] = Field(min_length=1)
    boundary: list[Boundary] = Field(min_length=1)
    loads: list[LoadSpec] = Field(default_factory=list)
    solver: SolverOptions = Field(default_factory=SolverOptions)


def _first_error(exc: ValidationError) -> str:
    error = exc.errors()[0]
    where = ".".join(str(p) for p in error["loc"])
    return f"{where}: {error['msg'].removeprefix('Value error, ')}" if where else error["msg"].removeprefix("Value error, ")


def load_case(path: str | Path) -> tuple[Case, Path]:
    """Parse and validate a case file; returns the case and its folder."""
    from workbench.io import read_text

    path = Path(path)
    text = read_text(path, noun="case")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorkbenchError(f"not a valid TOML case ({exc})", source=path) from None
    if data.get("format") != CASE_FORMAT:
        raise WorkbenchError(f"format must be {CASE_FORMAT!r}, got {data.get('format')!r}", source=path)
    try:
        case = Case.model_validate(data)
    except ValidationError as exc:
        raise WorkbenchError(_first_error(exc), source=path) from None
    for index, load in enumerate(case.loads, 1):
        _check_ramp(load.steps, case.steps, f"loads[{index}]", path)
    for index, bc in enumerate(case.boundary, 1):
        _check_ramp(bc.steps, case.steps, f"boundary[{index}]", path)
    return case, path.parent


def _check_ramp(ramp, steps, where, path):
    if ramp is not None and not (1 <= ramp[0] <= ramp[1] <= steps):
        raise WorkbenchError(f"{where}.steps {list(ramp)} must satisfy 1 <= first <= last <= {steps}", source=path)


def select_nodes(mesh: TetMesh, select: Select, *, source=None) -> np.ndarray:
    """Node indices ``select`` picks in ``mesh`` (one-line error if it picks none)."""
    points = mesh.points
    diagonal = float(np.linalg.norm(points.max(0) - points.min(0)))
    if select.node_set is not None:
        if select.node_set not in mesh.node_sets:
            known = ", ".join(sorted(mesh.node_sets)) or "none"
            raise WorkbenchError(f"unknown node set {select.node_set!r} (the mesh has: {known})", source=source)
        nodes = mesh.node_sets[select.node_set]
    elif select.plane is not None:
        axis = AXES[select.plane]
        extreme = points[:, axis].min() if select.at == "min" else points[:, axis].max()
        tolerance = select.tolerance_mm or 1e-6 * diagonal
        nodes = np.flatnonzero(np.abs(points[:, axis] - extreme) <= tolerance)
    else:
        distance = np.linalg.norm(points - np.asarray(select.point), axis=1)
        nearest = int(np.argmin(distance))
        tolerance = select.tolerance_mm or 1e-6 * diagonal
        if distance[nearest] > tolerance:
            raise WorkbenchError(f"no node at {select.describe()}: the nearest is {distance[nearest]:.3g} mm away "
                                 f"(tolerance_mm {tolerance:.3g})", source=source)
        nodes = np.array([nearest])
    if len(nodes) == 0:
        raise WorkbenchError(f"{select.describe()} selects no node", source=source)
    return np.asarray(nodes, dtype=np.int64)


def build_problem(case: Case, folder: Path, *, source=None):
    """The solver's :class:`~workbench_fe.solver.Problem` for ``case`` (mesh read from its folder)."""
    from workbench_fe.materials import material_from
    from workbench_fe.solver import Dirichlet, Problem

    mesh_path = (folder / case.mesh)
    mesh = read_tet_mesh(mesh_path)
    materials = []
    for index, document in enumerate(case.materials, 1):
        try:
            materials.append(material_from(document))
        except ValidationError as exc:
            raise WorkbenchError(f"materials[{index}] ({document.get('model')}): {_first_error(exc)}", source=source) from None
        except ValueError as exc:
            raise WorkbenchError(f"materials[{index}]: {exc}", source=source) from None
    element_material = _assign_regions(mesh, materials, source)
    fibres = mesh.fibres
    if fibres is None and any(m.needs_fibres for m in materials):
        raise WorkbenchError(f"{mesh_path.name} has no fibre directions (cell data 'fibre'), which "
                             f"{next(m.model for m in materials if m.needs_fibres)} needs; mesh it with "
                             "'workbench fe mesh' or add them", source=source)
    problem = Problem(mesh.points, mesh.tetrahedra, materials, element_material, fibres=fibres, tet_mesh=mesh)
    for index, bc in enumerate(case.boundary, 1):
        nodes = select_nodes(mesh, bc.select, source=source)
        name = bc.name or f"boundary{index}"
        for axis in bc.fix:
            problem.dirichlet.append(Dirichlet(name, problem.nodal_dofs(nodes, [AXES[axis]]), np.zeros(len(nodes)), bc.steps))
        for axis, value in bc.displace.items():
            problem.dirichlet.append(Dirichlet(name, problem.nodal_dofs(nodes, [AXES[axis]]),
                                               np.full(len(nodes), float(value)), bc.steps))
    from workbench_fe.solver import Load

    for index, spec in enumerate(case.loads, 1):
        name = spec.name or f"load{index}"
        if spec.force_N is not None:
            nodes = select_nodes(mesh, spec.select, source=source)
            problem.traction_load(name, nodes, spec.force_N, ramp=spec.steps)
        else:
            elements = None
            if spec.region is not None:
                elements = _region_elements(mesh, spec.region, source)
            problem.loads.append(Load(name, contractile_strain=spec.contractile_strain, elements=elements, ramp=spec.steps))
    return problem


def _region_elements(mesh, region, source):
    if mesh.regions is None:
        raise WorkbenchError(f"region {region!r} given but the mesh has no cell data 'region'", source=source)
    elements = np.flatnonzero(mesh.regions.astype(str) == str(region))
    if len(elements) == 0:
        raise WorkbenchError(f"unknown region {region!r} (the mesh has: {sorted(set(mesh.regions.tolist()))})", source=source)
    return elements


def _assign_regions(mesh, materials, source) -> np.ndarray:
    assigned = np.full(len(mesh.tetrahedra), -1)
    for index, material in enumerate(materials):
        if material.region is None:
            assigned[assigned < 0] = index
        else:
            assigned[_region_elements(mesh, material.region, source)] = index
    if np.any(assigned < 0):
        raise WorkbenchError(f"{int(np.sum(assigned < 0))} elements have no material (give a material without region)",
                             source=source)
    return assigned
