"""A case for the tools users already trust: FEBio ``.feb`` (spec 4.0) and Abaqus ``.inp``.

Both files carry the mesh (linear tetrahedra), every node set of the mesh and of the case's
selections, the materials, the fixed and prescribed displacements and the loads, as the
workbench applies them: a force load becomes a uniform traction on its facets in FEBio and the
same consistent nodal forces the solver uses (``*CLOAD``) in Abaqus.

========================  =================================  ==========================================
material                  FEBio                              Abaqus
========================  =================================  ==========================================
``neo_hookean``           ``neo-Hookean`` (E, v from μ, κ)   ``*HYPERELASTIC, NEO HOOKE`` (C10 = μ/2, D1 = 2/κ)
``mooney_rivlin``         ``Mooney-Rivlin`` (c1, c2, k)      ``*HYPERELASTIC, MOONEY-RIVLIN`` (C10, C01, D1)
``veronda_westmann``      ``Veronda-Westmann`` when c2 =     none built in: written as neo-Hookean with
                          −c1 β / 2 (FEBio's form), else     the same initial shear modulus, with a note
                          as below
``humphrey_yin``          none built in: neo-Hookean with    as FEBio
                          the same initial shear modulus
                          and a note
Prony terms               ``uncoupled viscoelastic``         ``*VISCOELASTIC, TIME=PRONY`` (g, k = 0, τ)
========================  =================================  ==========================================

Contractile strains have no counterpart in either tool and are left out with a note.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError

AXES = "xyz"


def _problem(case_path):
    from workbench_fe.case import build_problem, load_case, select_nodes

    case, folder = load_case(case_path)
    problem = build_problem(case, folder, source=case_path)
    sets = dict(problem.tet_mesh.node_sets)
    for index, bc in enumerate(case.boundary, 1):
        sets[bc.name or f"boundary{index}"] = select_nodes(problem.tet_mesh, bc.select)
    for index, load in enumerate(case.loads, 1):
        if load.select is not None:
            sets[load.name or f"load{index}"] = select_nodes(problem.tet_mesh, load.select)
    return case, problem, sets


def _equivalent_neo_hookean(material, notes, target):
    notes.append(f"{target} has no {material.model}; written as neo-Hookean with its initial shear modulus "
                 f"{material.initial_shear_modulus():.4g} MPa (the nonlinearity is lost)")
    return material.initial_shear_modulus()


def _load_facets(problem, nodes) -> np.ndarray:
    facets = problem.mesh.facets[:, problem.boundary_facets_of(nodes)].T
    # orient each facet outwards (away from its tetrahedron's fourth node)
    centre = problem.points.mean(axis=0)
    p = problem.points[facets]
    outward = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p.mean(axis=1) - centre) >= 0
    facets[~outward] = facets[~outward][:, [0, 2, 1]]
    return facets


def export_case(case_path: str | Path, out: str | Path) -> list[str]:
    """Write ``case_path`` as ``out`` (``.feb`` or ``.inp`` by suffix); returns the notes on
    what the target cannot represent."""
    out = Path(out)
    case, problem, sets = _problem(case_path)
    notes: list[str] = []
    if any(load.contractile_strain for load in problem.loads):
        notes.append("contractile strains have no counterpart in FEBio or Abaqus and are left out")
    if out.suffix.lower() == ".feb":
        text = _feb(case, problem, sets, notes)
    elif out.suffix.lower() == ".inp":
        text = _inp(case, problem, sets, notes)
    else:
        raise WorkbenchError("give a .feb or .inp file name", source=out)
    from workbench.io import write_text

    write_text(out, text)
    return notes


# -- FEBio ------------------------------------------------------------------------------------
def _feb_material(parent, index, material, notes):
    elastic = ET.Element("material", id=str(index), name=f"material{index}")
    model = material.model
    if model == "veronda_westmann" and not np.isclose(material.c2, -material.c1 * material.beta / 2.0):
        model = "fallback"
    if model == "mooney_rivlin":
        elastic.set("type", "Mooney-Rivlin")
        _values(elastic, c1=material.c10, c2=material.c01, k=material.bulk)
    elif model == "veronda_westmann":
        elastic.set("type", "Veronda-Westmann")
        _values(elastic, c1=material.c1, c2=material.beta, k=material.bulk)
    else:
        mu = material.mu if model == "neo_hookean" else _equivalent_neo_hookean(material, notes, "FEBio")
        kappa = material.bulk
        elastic.set("type", "neo-Hookean")
        _values(elastic, E=9 * kappa * mu / (3 * kappa + mu), v=(3 * kappa - 2 * mu) / (2 * (3 * kappa + mu)))
    if not material.prony:
        parent.append(elastic)
        return
    if elastic.get("type") == "neo-Hookean":
        notes.append("FEBio's 'uncoupled viscoelastic' needs an uncoupled elastic part; the neo-Hookean "
                     "written as Mooney-Rivlin with c2 = 0")
        for child in list(elastic):
            elastic.remove(child)
        elastic.set("type", "Mooney-Rivlin")
        mu = material.mu if material.model == "neo_hookean" else material.initial_shear_modulus()
        _values(elastic, c1=mu / 2.0, c2=0.0, k=material.bulk)
    wrapper = ET.SubElement(parent, "material", id=str(index), name=f"material{index}", type="uncoupled viscoelastic")
    terms = {f"g{i}": p.g for i, p in enumerate(material.prony, 1)}
    terms.update({f"t{i}": p.tau_s for i, p in enumerate(material.prony, 1)})
    _values(wrapper, g0=1.0 - sum(p.g for p in material.prony), **terms)
    elastic.tag = "elastic"
    for key in ("id", "name"):
        elastic.attrib.pop(key)
    wrapper.append(elastic)


def _values(element, **values):
    for key, value in values.items():
        ET.SubElement(element, key).text = f"{float(value):.10g}"


def _ids(nodes) -> str:
    return ",".join(str(int(n) + 1) for n in nodes)


def _feb(case, problem, sets, notes) -> str:
    root = ET.Element("febio_spec", version="4.0")
    ET.SubElement(root, "Module", type="solid")
    control = ET.SubElement(root, "Control")
    ET.SubElement(control, "analysis").text = "STATIC" if not any(m.prony for m in problem.materials) else "DYNAMIC"
    duration = case.duration_s or float(case.steps)
    ET.SubElement(control, "time_steps").text = str(case.steps)
    ET.SubElement(control, "step_size").text = f"{duration / case.steps:.10g}"
    materials = ET.SubElement(root, "Material")
    for index, material in enumerate(problem.materials, 1):
        _feb_material(materials, index, material, notes)
    mesh = ET.SubElement(root, "Mesh")
    nodes = ET.SubElement(mesh, "Nodes", name="all")
    for i, p in enumerate(problem.points, 1):
        ET.SubElement(nodes, "node", id=str(i)).text = ",".join(f"{c:.10g}" for c in p)
    tets = problem.mesh.t.T
    for index in range(len(problem.materials)):
        part = ET.SubElement(mesh, "Elements", type="tet4", name=f"part{index + 1}")
        for e in np.flatnonzero(problem.element_material == index):
            ET.SubElement(part, "elem", id=str(e + 1)).text = _ids(tets[e])
    for name, members in sets.items():
        ET.SubElement(mesh, "NodeSet", name=name).text = _ids(members)
    force_loads = [(load, load.nodes) for load in problem.loads if load.vector is not None]
    for load, members in force_loads:
        surface = ET.SubElement(mesh, "Surface", name=f"{load.name}_surface")
        for i, facet in enumerate(_load_facets(problem, members), 1):
            ET.SubElement(surface, "tri3", id=str(i)).text = _ids(facet)
    domains = ET.SubElement(root, "MeshDomains")
    for index in range(len(problem.materials)):
        ET.SubElement(domains, "SolidDomain", name=f"part{index + 1}", mat=f"material{index + 1}")
    boundary = ET.SubElement(root, "Boundary")
    for index, bc in enumerate(case.boundary, 1):
        name = bc.name or f"boundary{index}"
        if bc.fix:
            fixed = ET.SubElement(boundary, "bc", name=f"{name}_fixed", type="zero displacement", node_set=name)
            for axis in AXES:
                ET.SubElement(fixed, f"{axis}_dof").text = "1" if axis in bc.fix else "0"
        for axis, value in bc.displace.items():
            moved = ET.SubElement(boundary, "bc", name=f"{name}_{axis}", type="prescribed displacement", node_set=name)
            ET.SubElement(moved, "dof").text = axis
            ET.SubElement(moved, "value", lc="1").text = f"{value:.10g}"
            ET.SubElement(moved, "relative").text = "0"
    loads = ET.SubElement(root, "Loads")
    for load, members in force_loads:
        total = problem.load_total(load)
        area = _area(problem, _load_facets(problem, members))
        traction = ET.SubElement(loads, "surface_load", name=load.name, type="traction", surface=f"{load.name}_surface")
        ET.SubElement(traction, "scale", lc="1").text = "1"
        ET.SubElement(traction, "traction").text = ",".join(f"{t:.10g}" for t in total / area)
    load_data = ET.SubElement(root, "LoadData")
    curve = ET.SubElement(load_data, "load_controller", id="1", name="ramp", type="loadcurve")
    points = ET.SubElement(curve, "points")
    ET.SubElement(points, "pt").text = "0,0"
    ET.SubElement(points, "pt").text = f"{duration:.10g},1"
    output = ET.SubElement(root, "Output")
    plot = ET.SubElement(output, "plotfile", type="febio")
    for variable in ("displacement", "stress"):
        ET.SubElement(plot, "var", type=variable)
    for note in notes:
        root.insert(0, ET.Comment(f" workbench: {note} "))
    ET.indent(root)
    return '<?xml version="1.0" encoding="ISO-8859-1"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _area(problem, facets) -> float:
    p = problem.points[facets]
    return float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())


# -- Abaqus -----------------------------------------------------------------------------------
def _inp_material(index, material, notes) -> list[str]:
    lines = [f"*MATERIAL, NAME=MATERIAL{index}"]
    if material.model == "mooney_rivlin":
        lines += ["*HYPERELASTIC, MOONEY-RIVLIN", f"{material.c10:.10g}, {material.c01:.10g}, {2.0 / material.bulk:.10g}"]
    else:
        mu = material.mu if material.model == "neo_hookean" else _equivalent_neo_hookean(material, notes, "Abaqus")
        lines += ["*HYPERELASTIC, NEO HOOKE", f"{mu / 2.0:.10g}, {2.0 / material.bulk:.10g}"]
    if material.prony:
        lines.append("*VISCOELASTIC, TIME=PRONY")
        lines += [f"{p.g:.10g}, 0., {p.tau_s:.10g}" for p in material.prony]
    return lines


def _inp(case, problem, sets, notes) -> str:
    lines = ["*HEADING", f"workbench case {case.mesh} (mm, N, MPa, s)", "*NODE"]
    lines += [f"{i}, {p[0]:.10g}, {p[1]:.10g}, {p[2]:.10g}" for i, p in enumerate(problem.points, 1)]
    tets = problem.mesh.t.T
    for index, material in enumerate(problem.materials, 1):
        lines.append(f"*ELEMENT, TYPE=C3D4H, ELSET=PART{index}")
        lines += [f"{e + 1}, {_ids(tets[e]).replace(',', ', ')}" for e in np.flatnonzero(problem.element_material == index - 1)]
    for name, members in sets.items():
        lines.append(f"*NSET, NSET={name.upper()}")
        ids = [str(int(n) + 1) for n in members]
        lines += [", ".join(ids[i:i + 16]) for i in range(0, len(ids), 16)]
    for index, material in enumerate(problem.materials, 1):
        lines.append(f"*SOLID SECTION, ELSET=PART{index}, MATERIAL=MATERIAL{index}")
        lines.append(",")
    for index, material in enumerate(problem.materials, 1):
        lines += _inp_material(index, material, notes)
    duration = case.duration_s or float(case.steps)
    lines += ["*STEP, NLGEOM=YES, INC=1000", "*STATIC" if not any(m.prony for m in problem.materials) else "*VISCO",
              f"{duration / case.steps:.10g}, {duration:.10g}", "*BOUNDARY"]
    for index, bc in enumerate(case.boundary, 1):
        name = (bc.name or f"boundary{index}").upper()
        lines += [f"{name}, {AXES.index(axis) + 1}, {AXES.index(axis) + 1}, 0." for axis in bc.fix]
        lines += [f"{name}, {AXES.index(axis) + 1}, {AXES.index(axis) + 1}, {value:.10g}" for axis, value in bc.displace.items()]
    for load in problem.loads:
        if load.vector is None:
            continue
        lines.append("*CLOAD")
        for c in range(3):
            dofs = problem.vector_basis.nodal_dofs[c]
            for node in np.flatnonzero(load.vector[dofs]):
                lines.append(f"{node + 1}, {c + 1}, {load.vector[dofs[node]]:.10g}")
    lines += ["*OUTPUT, FIELD, VARIABLE=PRESELECT", "*END STEP"]
    header = [f"** workbench: {note}" for note in notes]
    return "\n".join(header + lines) + "\n"
