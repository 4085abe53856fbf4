"""Finite elements of the soft tissues (issue 15) against closed forms: the tangent against
finite differences of the stress, the patch test, incompressible uniaxial tension of every
material, the Prony closed form of a QLV bar and a QLV block, mesh quality and Laplace fibres on
a meshed cylinder, exports parsed back, and the bad inputs of the issue."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("skfem")
pytest.importorskip("pymetis")

from workbench_fe.materials import Prony, isochoric_response, material_from  # noqa: E402
from workbench_fe.qlv import TrevisanBar, qlv_tension, relaxation  # noqa: E402
from workbench_fe.solver import Dirichlet, Problem  # noqa: E402
from workbench_fe.tensors import Kinematics  # noqa: E402
from workbench_fe.volume_mesh import TetMesh, read_tet_mesh, write_tet_mesh  # noqa: E402

MATERIALS = {
    "neo_hookean": dict(mu=0.1, bulk=200.0),
    "mooney_rivlin": dict(c10=0.04, c01=0.01, bulk=200.0),
    "veronda_westmann": dict(c1=0.02, beta=1.5, c2=-0.005, bulk=200.0),
    "humphrey_yin": dict(c=0.02, b=2.0, A=0.03, a=4.0, bulk=200.0),
}


def box(nx=3, ny=3, nz=6, size=(10.0, 10.0, 20.0)) -> TetMesh:
    from skfem import MeshTet

    m = MeshTet.init_tensor(*(np.linspace(0, s, n + 1) for s, n in zip(size, (nx, ny, nz))))
    mesh = TetMesh(m.p.T.copy(), m.t.T.copy(), fibres=np.tile([0.0, 0.0, 1.0], (m.t.shape[1], 1)))
    flipped = mesh.volumes() < 0
    mesh.tetrahedra[flipped] = mesh.tetrahedra[flipped][:, [0, 2, 1, 3]]
    return mesh


def problem_on(mesh: TetMesh, model: str, parameters: dict, **extra) -> Problem:
    material = material_from({"model": model, "parameters": parameters, **extra})
    return Problem(mesh.points, mesh.tetrahedra, [material], np.zeros(len(mesh.tetrahedra), int), fibres=mesh.fibres)


def uniaxial_supports(problem: Problem, points: np.ndarray) -> None:
    """Bottom face z-fixed, one corner pinned in x and y, a second corner in y: free lateral contraction."""
    bottom = np.flatnonzero(np.isclose(points[:, 2], 0))
    problem.dirichlet.append(Dirichlet("bottom", problem.nodal_dofs(bottom, [2]), np.zeros(len(bottom))))
    origin = np.flatnonzero(np.isclose(points, 0).all(axis=1))
    problem.dirichlet.append(Dirichlet("origin", problem.nodal_dofs(origin, [0, 1]), np.zeros(2)))
    corner = np.flatnonzero(np.isclose(points, [points[:, 0].max(), 0, 0]).all(axis=1))
    problem.dirichlet.append(Dirichlet("corner", problem.nodal_dofs(corner, [1]), np.zeros(1)))


# -- the tangent ------------------------------------------------------------------------------
@pytest.mark.parametrize("model", sorted(MATERIALS))
def test_stress_and_tangent_are_the_derivatives_of_the_energy(model):
    rng = np.random.default_rng(1)
    F = np.eye(3)[:, :, None] + 0.2 * rng.standard_normal((3, 3, 5))
    N = rng.standard_normal((3, 5))
    N /= np.linalg.norm(N, axis=0)
    parameters = dict(MATERIALS[model], **({"T0": 0.7} if model == "humphrey_yin" else {}))
    material = material_from({"model": model, "parameters": parameters})
    zeta = -0.03
    _, P, A = isochoric_response(material, Kinematics(F, N), zeta)
    h = 1e-6
    for k in range(3):
        for m in range(3):
            plus, minus = F.copy(), F.copy()
            plus[k, m] += h
            minus[k, m] -= h
            Wp, Pp, _ = isochoric_response(material, Kinematics(plus, N), zeta)
            Wm, Pm, _ = isochoric_response(material, Kinematics(minus, N), zeta)
            np.testing.assert_allclose(P[k, m], (Wp - Wm) / (2 * h), rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(A[:, :, k, m], (Pp - Pm) / (2 * h), rtol=1e-6, atol=1e-8)


def test_assembled_stiffness_is_the_derivative_of_the_assembled_force():
    mesh = box(2, 2, 3)
    problem = problem_on(mesh, "humphrey_yin", MATERIALS["humphrey_yin"])
    rng = np.random.default_rng(2)
    u = 0.05 * rng.standard_normal(problem.ndof)
    zeta = np.zeros(len(mesh.tetrahedra))
    _, force, tangent, _ = problem.evaluate(u, zeta)
    K = tangent.condensed().toarray()
    h = 1e-6
    for dof in rng.choice(problem.ndof, 8, replace=False):
        step = np.zeros(problem.ndof)
        step[dof] = h
        numeric = (problem.evaluate(u + step, zeta, tangent=False)[1] - problem.evaluate(u - step, zeta, tangent=False)[1]) / (2 * h)
        np.testing.assert_allclose(K[:, dof], numeric, rtol=1e-5, atol=1e-7 * np.abs(K).max())


@pytest.mark.parametrize("model", sorted(MATERIALS))
def test_compiled_tangent_equals_the_fourth_order_tensor_route(model):
    """The compiled kernel builds the tangent from the invariants' derivatives; the reference
    contracts the (3, 3, 3, 3) tangent of ``isochoric_response`` plus the pressure term."""
    mesh = box(2, 2, 3)
    problem = problem_on(mesh, model, {**MATERIALS[model], **({"T0": 0.7} if model == "humphrey_yin" else {})})
    u = 0.05 * np.random.default_rng(3).standard_normal(problem.ndof)
    zeta = np.full(len(mesh.tetrahedra), -0.02)
    _, _, tangent, details = problem.evaluate(u, zeta)
    kin = details["kin"]
    _, _, A = isochoric_response(problem.materials[0], kin, zeta)
    pressure = problem._tetrahedra.centroid_value(details["pressure"])
    reference = problem._tetrahedra.stiffness(A + pressure * kin.volumetric()[1]).toarray()
    np.testing.assert_allclose(tangent.stiffness.toarray(), reference, rtol=0, atol=1e-12 * np.abs(reference).max())


def test_reused_factorisation_converges_to_the_freshly_factorised_solution():
    """GMRES on the last factorised tangent (the default) against a factorisation of every
    tangent: the same displacements to the solver's tolerance, with fewer factorisations."""
    from workbench_fe.solver import FreshFactorisation, Load, ReusedFactorisation

    mesh = box(3, 3, 6)
    parameters = dict(c=0.002, b=2.0, A=0.0, a=1.0, T0=0.7, bulk=100.0)
    solutions, iterations = [], []
    reusing, fresh_route = ReusedFactorisation(), FreshFactorisation()
    for linear in (reusing, fresh_route):
        problem = problem_on(mesh, "humphrey_yin", parameters)
        uniaxial_supports(problem, mesh.points)
        top = np.flatnonzero(np.isclose(mesh.points[:, 2], 20.0))
        problem.traction_load("pull", top, [0.0, 0.0, 0.7 * 100.0], ramp=(1, 2))
        problem.loads.append(Load("activation", contractile_strain=-0.05, ramp=(3, 3)))
        results = problem.solve(steps=3, tolerance=1e-10, linear_solver=linear)
        solutions.append(np.array([r.displacement for r in results]))
        iterations.append(sum(r.iterations for r in results))
    reused, fresh = solutions
    np.testing.assert_allclose(reused, fresh, rtol=0, atol=1e-8 * np.abs(fresh).max())
    assert fresh_route.factorisations == iterations[1]
    assert reusing.krylov_iterations > 0 and reusing.factorisations < iterations[0]


# -- patch test -------------------------------------------------------------------------------
@pytest.mark.parametrize("model", ["neo_hookean", "humphrey_yin"])
def test_patch_test_is_exact(model):
    """Boundary nodes moved by an affine map: the interior nodes follow it to 1e-10 and every
    element carries the same stress."""
    mesh = box(3, 3, 3, (10.0, 10.0, 10.0))
    # jitter the interior nodes so that the mesh is irregular
    points = mesh.points.copy()
    interior = np.flatnonzero(((points > 0) & (points < 10)).all(axis=1))
    points[interior] += np.random.default_rng(3).uniform(-1.0, 1.0, (len(interior), 3))
    mesh = TetMesh(points, mesh.tetrahedra, fibres=np.tile([0.3, 0.4, np.sqrt(0.75)], (len(mesh.tetrahedra), 1)))
    problem = problem_on(mesh, model, MATERIALS[model])
    gradient = np.array([[0.08, 0.02, -0.01], [0.0, -0.05, 0.03], [0.04, 0.01, 0.12]])
    boundary = np.setdiff1d(np.arange(len(points)), interior)
    for c in range(3):
        problem.dirichlet.append(Dirichlet(f"affine{c}", problem.nodal_dofs(boundary, [c]), (points[boundary] @ gradient.T)[:, c]))
    result = problem.solve(steps=2, tolerance=1e-12)[-1]
    np.testing.assert_allclose(result.displacement, points @ gradient.T, atol=1e-10)
    assert np.ptp(result.cauchy, axis=0).max() < 1e-10 * np.abs(result.cauchy).max()


# -- uniaxial tension against the incompressible closed form ------------------------------------
def closed_form_nominal_stress(model: str, p: dict, stretch: float) -> float:
    """``P = dŴ/dλ`` along incompressible uniaxial tension (I1 = λ² + 2/λ, I2 = 2λ + 1/λ², fibre
    along the load): ``σ = λ P = 2(λ² − 1/λ)(W1 + W2/λ) + λ W_f'(λ)``, written from the papers'
    energies, independently of the package."""
    lam = stretch
    i1 = lam ** 2 + 2 / lam
    w1 = w2 = fibre = 0.0
    if model == "neo_hookean":
        w1 = p["mu"] / 2
    elif model == "mooney_rivlin":
        w1, w2 = p["c10"], p["c01"]
    elif model == "veronda_westmann":
        w1, w2 = p["c1"] * p["beta"] * np.exp(p["beta"] * (i1 - 3)), p["c2"]
    elif model == "humphrey_yin":
        w1 = p["c"] * p["b"] * np.exp(p["b"] * (i1 - 3))
        fibre = p["A"] * 2 * p["a"] * (lam - 1) * np.exp(p["a"] * (lam - 1) ** 2)
    return w1 * (2 * lam - 2 / lam ** 2) + w2 * (2 - 2 / lam ** 3) + fibre


@pytest.mark.parametrize("model", sorted(MATERIALS))
def test_uniaxial_tension_equals_the_closed_form(model):
    mesh = box(2, 2, 4)
    problem = problem_on(mesh, model, MATERIALS[model])
    uniaxial_supports(problem, mesh.points)
    top = np.flatnonzero(np.isclose(mesh.points[:, 2], 20.0))
    problem.dirichlet.append(Dirichlet("top", problem.nodal_dofs(top, [2]), np.full(len(top), 6.0)))  # λ = 1.3
    results = problem.solve(steps=6)
    for result in results:
        stretch = 1 + result.displacement[top, 2].mean() / 20.0
        nominal = -result.reactions["bottom"][2] / 100.0
        expected = closed_form_nominal_stress(model, MATERIALS[model], stretch)
        assert abs(nominal - expected) <= 0.005 * abs(expected), (stretch, nominal, expected)
    assert np.isclose(1 + results[-1].displacement[top, 2].mean() / 20.0, 1.3)


def test_active_fibres_shorten_under_a_held_load():
    """Zajac's contractile strain ζ^CE at a held traction: the series element's slack moves by
    ζ, so the fibre stretch drops by about |ζ| (seed §5.4.2)."""
    mesh = box(2, 2, 4)
    parameters = dict(c=0.002, b=2.0, A=0.0, a=1.0, T0=0.7, bulk=100.0)
    problem = problem_on(mesh, "humphrey_yin", parameters)
    uniaxial_supports(problem, mesh.points)
    from workbench_fe.solver import Load

    top = np.flatnonzero(np.isclose(mesh.points[:, 2], 20.0))
    problem.traction_load("pull", top, [0.0, 0.0, 0.7 * 100.0], ramp=(1, 4))
    problem.loads.append(Load("activation", contractile_strain=-0.075, ramp=(5, 8)))
    results = problem.solve(steps=8)
    passive = 1 + results[3].displacement[top, 2].mean() / 20.0
    active = 1 + results[-1].displacement[top, 2].mean() / 20.0
    # nominal fibre stress 0.7 MPa = T0 (f_SE + f_PE): λ - 1 - ζ solves 0.1 (e^{100 x} - 1) + 4 (λ-1)² ≈ 1
    assert 1.015 < passive < 1.03
    assert active < passive - 0.06


# -- QLV ----------------------------------------------------------------------------------------
def test_qlv_bar_relaxation_equals_the_prony_closed_form():
    bar = TrevisanBar(A=2.0, B=30.0)
    prony = [Prony(g=0.3, tau_s=0.2), Prony(g=0.2, tau_s=5.0)]
    ramp_s, peak = 0.05, 1.06
    target = bar.elastic_tension(peak)
    # a stretch history whose elastic tension rises linearly over the ramp, then holds
    times = np.concatenate([np.linspace(0, ramp_s, 6), np.linspace(ramp_s, 20.0, 400)[1:]])
    from scipy.optimize import brentq

    stretch = np.array([brentq(lambda s: bar.elastic_tension(s) - target * min(t / ramp_s, 1.0), 1.0, 1.2)
                        if t > 0 else 1.0 for t in times])
    tension = qlv_tension(bar, prony, times, stretch)
    after = times >= ramp_s
    t = times[after]
    g_inf = 1 - sum(p.g for p in prony)
    closed = target * (g_inf + sum(p.g * p.tau_s / ramp_s * np.exp(-t / p.tau_s) * np.expm1(ramp_s / p.tau_s) for p in prony))
    np.testing.assert_allclose(tension[after], closed, rtol=5e-3)
    np.testing.assert_allclose(relaxation(prony, [0.0, 1e6]), [1.0, g_inf])


def test_three_dimensional_qlv_block_relaxes_as_its_prony_series():
    mesh = box(2, 2, 3)
    prony = [{"g": 0.4, "tau_s": 2.0}]
    problem = problem_on(mesh, "neo_hookean", dict(mu=0.1, bulk=500.0), prony=prony)
    uniaxial_supports(problem, mesh.points)
    top = np.flatnonzero(np.isclose(mesh.points[:, 2], 20.0))
    problem.dirichlet.append(Dirichlet("top", problem.nodal_dofs(top, [2]), np.full(len(top), 2.0), ramp=(1, 1)))
    steps, dt = 40, 0.25
    results = problem.solve(steps=steps, duration_s=steps * dt)
    force = np.array([-r.reactions["bottom"][2] for r in results])
    # stretch applied over the first step (T^e linear in time within it), then held
    g = prony[0]["g"]
    tau = prony[0]["tau_s"]
    elastic = problem_on(mesh, "neo_hookean", dict(mu=0.1, bulk=500.0))
    uniaxial_supports(elastic, mesh.points)
    elastic.dirichlet.append(Dirichlet("top", elastic.nodal_dofs(top, [2]), np.full(len(top), 2.0)))
    instant = -elastic.solve(steps=1)[-1].reactions["bottom"][2]
    t = np.array([r.time_s for r in results])
    closed = instant * ((1 - g) + g * tau / dt * np.exp(-t / tau) * np.expm1(dt / tau))
    np.testing.assert_allclose(force, closed, rtol=5e-3)


# -- meshing ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cylinder_mesh(tmp_path_factory):
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("pytetwild")
    folder = tmp_path_factory.mktemp("fe_mesh")
    surface = trimesh.creation.cylinder(radius=6.0, height=40.0, sections=32)
    surface.apply_translation([0, 0, 20.0])
    surface.export(folder / "muscle.ply")
    out = folder / "muscle.vtu"
    run = subprocess.run([sys.executable, "-m", "workbench.cli", "fe", "mesh", str(folder / "muscle.ply"), "--out", str(out),
                          "--edge-length", "4", "--patch", "origin=0,0,0", "--patch", "insertion=0,0,40",
                          "--patch-radius", "4"], capture_output=True, text=True, encoding="utf-8", cwd=folder)
    assert run.returncode == 0, run.stderr
    # fTetWild's scratch file stays out of the user's folder
    assert sorted(p.name for p in folder.iterdir()) == ["muscle.json", "muscle.ply", "muscle.vtu"]
    return out, float(surface.volume)


def test_meshed_cylinder_has_good_tetrahedra_node_sets_and_axial_fibres(cylinder_mesh):
    path, volume = cylinder_mesh
    report = json.loads(path.with_suffix(".json").read_text())
    mesh = read_tet_mesh(path)
    assert report["tetrahedra"] == len(mesh.tetrahedra) > 300
    assert report["min_dihedral_deg"] > 5.0
    assert report["radius_ratio"]["p1"] > 0.2
    assert abs(mesh.volumes().sum() - volume) < 0.02 * volume
    assert abs(report["volume_error_percent"]) < 2.0
    for name, z in (("origin", 0.0), ("insertion", 40.0)):
        nodes = mesh.node_sets[name]
        assert len(nodes) >= 3 and np.all(np.linalg.norm(mesh.points[nodes] - [0, 0, z], axis=1) <= 4.0 + 1e-9)
    assert np.mean(np.abs(mesh.fibres[:, 2])) > 0.95


def test_open_surface_is_refused_naming_where(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    surface = trimesh.creation.cylinder(radius=6.0, height=40.0, sections=16)
    surface.update_faces(np.arange(len(surface.faces)) != 0)
    surface.export(tmp_path / "open.ply")
    run = subprocess.run([sys.executable, "-m", "workbench.cli", "fe", "mesh", str(tmp_path / "open.ply"), "--out",
                          str(tmp_path / "m.vtu")], capture_output=True, text=True, encoding="utf-8")
    assert run.returncode == 2
    assert "open.ply: surface is open: 3 boundary edges, the first at (" in run.stderr
    assert "Traceback" not in run.stderr and not (tmp_path / "m.vtu").exists()


def test_self_intersecting_surface_is_refused(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    a = trimesh.creation.box(extents=(10, 10, 10))
    b = trimesh.creation.box(extents=(10, 10, 10))
    b.apply_translation([5, 5, 5])
    both = trimesh.util.concatenate([a, b])
    both.export(tmp_path / "crossing.ply")
    run = subprocess.run([sys.executable, "-m", "workbench.cli", "fe", "mesh", str(tmp_path / "crossing.ply"), "--out",
                          str(tmp_path / "m.vtu")], capture_output=True, text=True, encoding="utf-8")
    assert run.returncode == 2 and "surface intersects itself" in run.stderr


# -- cases, run folders, exports ----------------------------------------------------------------
CASE = """format = "workbench.fe-case/1"
mesh = "box.vtu"
steps = {steps}
[[materials]]
model = "{model}"
parameters = {parameters}
[[boundary]]
select = {{ plane = "z", at = "min" }}
fix = ["z"]
name = "bottom"
[[boundary]]
select = {{ point = [0.0, 0.0, 0.0] }}
fix = ["x", "y"]
[[boundary]]
select = {{ point = [10.0, 0.0, 0.0] }}
fix = ["y"]
[[loads]]
select = {{ plane = "z", at = "max" }}
force_N = [0.0, 0.0, {force}]
"""


def write_case(folder: Path, *, model="neo_hookean", parameters="{ mu = 0.1, bulk = 100.0 }", steps=3, force=4.0, extra="") -> Path:
    write_tet_mesh(box(2, 2, 4), folder / "box.vtu")
    case = folder / "case.toml"
    case.write_text(CASE.format(model=model, parameters=parameters, steps=steps, force=force) + extra)
    return case


def workbench(*args):
    return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, text=True, encoding="utf-8")


def test_solve_writes_steps_report_and_plot_matching_the_closed_form(tmp_path):
    import meshio

    case = write_case(tmp_path)
    run = workbench("fe", "solve", case, "--out", tmp_path / "run")
    assert run.returncode == 0, run.stderr
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["status"] == "converged" and len(report["steps"]) == 3
    linear = report["linear_solver"]
    assert linear["kind"] == "ReusedFactorisation" and 1 <= linear["factorisations"] <= report["newton_iterations"]
    last = report["steps"][-1]
    assert np.isclose(last["load_N"], 4.0) and np.allclose(last["reactions_N"]["bottom"], [0, 0, -4.0], atol=1e-6)
    stretch = 1 + last["elongation_mm"] / 20.0
    assert abs(4.0 / 100.0 - closed_form_nominal_stress("neo_hookean", {"mu": 0.1}, stretch)) < 0.005 * 0.04
    step = meshio.read(tmp_path / "run" / "step_003.vtu")
    assert step.point_data["displacement"].shape == (len(step.points), 3)
    assert step.cell_data["cauchy_stress"][0].shape[1] == 9
    assert (tmp_path / "run" / "force_elongation.png").stat().st_size > 1000


def test_a_step_that_does_not_converge_keeps_the_converged_ones(tmp_path):
    case = write_case(tmp_path, steps=3, force=4.0, extra="[solver]\nmax_iterations = 3\nmax_bisections = 0\n")
    # make the last step far too large for three Newton iterations
    text = case.read_text().replace("force_N = [0.0, 0.0, 4.0]", "force_N = [0.0, 0.0, 400.0]\nsteps = [3, 3]")
    case.write_text(text.replace('at = "max" }\nforce_N', 'at = "max" }\nforce_N'))
    run = workbench("fe", "solve", case, "--out", tmp_path / "run")
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "load step 3 did not converge" in run.stderr and "the 2 converged steps are in" in run.stderr
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["status"] == "failed" and [s["step"] for s in report["steps"]] == [1, 2]
    assert (tmp_path / "run" / "step_002.vtu").exists() and not (tmp_path / "run" / "step_003.vtu").exists()


@pytest.mark.parametrize("change, message", [
    (('plane = "z", at = "max"', 'node_set = "tendon"'), "unknown node set 'tendon' (the mesh has: none)"),
    (('model = "neo_hookean"', 'model = "rubber"'), "unknown material model 'rubber'"),
    (("mu = 0.1", "mu = -0.1"), "materials[1] (neo_hookean): mu: Input should be greater than 0"),
    (("point = [10.0, 0.0, 0.0]", "point = [10.0, 3.0, 0.0]"), "no node at point [10.0, 3.0, 0.0]"),
    (('format = "workbench.fe-case/1"', 'format = "other"'), "format must be 'workbench.fe-case/1'"),
    (('mesh = "box.vtu"', 'mesh = "missing.vtu"'), "missing.vtu: mesh file not found"),
])
def test_bad_cases_are_one_line_errors(tmp_path, change, message):
    case = write_case(tmp_path)
    case.write_text(case.read_text().replace(*change))
    run = workbench("fe", "solve", case, "--out", tmp_path / "run")
    assert run.returncode == 2, run.stderr
    assert message in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert not (tmp_path / "run").exists()


def test_unstable_veronda_westmann_constants_are_refused(tmp_path):
    case = write_case(tmp_path, model="veronda_westmann", parameters="{ c1 = 0.01, beta = 1.0, c2 = -0.02, bulk = 10.0 }")
    run = workbench("fe", "solve", case, "--out", tmp_path / "run")
    assert run.returncode == 2 and "initial shear modulus" in run.stderr and "must be positive" in run.stderr


def test_exports_parse_back_with_the_same_nodes_elements_and_sets(tmp_path):
    import meshio

    case = write_case(tmp_path, model="mooney_rivlin", parameters="{ c10 = 0.04, c01 = 0.01, bulk = 100.0 }")
    mesh = read_tet_mesh(tmp_path / "box.vtu")
    assert workbench("fe", "export", case, "--out", tmp_path / "case.feb").returncode == 0
    assert workbench("fe", "export", case, "--out", tmp_path / "case.inp").returncode == 0
    root = ET.parse(tmp_path / "case.feb").getroot()
    assert root.tag == "febio_spec" and root.get("version") == "4.0"
    nodes = np.array([[float(v) for v in n.text.split(",")] for n in root.iter("node")])
    elements = np.array([[int(v) for v in e.text.split(",")] for e in root.iter("elem")]) - 1
    np.testing.assert_allclose(nodes, mesh.points)
    np.testing.assert_array_equal(elements, mesh.tetrahedra)
    bottom = np.flatnonzero(np.isclose(mesh.points[:, 2], 0))
    sets = {s.get("name"): np.array([int(v) for v in s.text.split(",")]) - 1 for s in root.iter("NodeSet")}
    np.testing.assert_array_equal(np.sort(sets["bottom"]), bottom)
    material = root.find("Material/material")
    assert material.get("type") == "Mooney-Rivlin" and float(material.find("c1").text) == 0.04
    traction = np.array([float(v) for v in root.find("Loads/surface_load/traction").text.split(",")])
    np.testing.assert_allclose(traction, [0, 0, 4.0 / 100.0])
    _check_feb_schema(tmp_path / "case.feb")
    # meshio maps Abaqus' hybrid C3D4H to an unknown 'tetra4' (meshio 5.3); read it as C3D4
    text = (tmp_path / "case.inp").read_text()
    assert "TYPE=C3D4H" in text and "*HYPERELASTIC, MOONEY-RIVLIN" in text
    (tmp_path / "plain.inp").write_text(text.replace("C3D4H", "C3D4"))
    back = meshio.read(tmp_path / "plain.inp")
    np.testing.assert_allclose(back.points, mesh.points)
    np.testing.assert_array_equal(back.cells_dict["tetra"], mesh.tetrahedra)
    np.testing.assert_array_equal(np.sort(back.point_sets["BOTTOM"]), bottom)
    loads = [line.split(",") for line in text.split("*CLOAD\n")[1].split("*OUTPUT")[0].strip().splitlines()]
    assert np.isclose(sum(float(v) for _, dof, v in loads if dof.strip() == "3"), 4.0)


def _check_feb_schema(path: Path) -> None:
    lxml = pytest.importorskip("lxml.etree")
    schema = lxml.XMLSchema(lxml.parse(str(Path(__file__).parent / "data" / "febio_spec_4_subset.xsd")))
    document = lxml.parse(str(path))
    assert schema.validate(document), schema.error_log


def test_recipe_step_loads_the_case_with_an_action_lines_force(tmp_path):
    from workbench.plugins import RunContext, get_step

    step = get_step("fe.solve")
    write_case(tmp_path, force=1.0)
    forces = tmp_path / "FORCES.csv"
    forces.write_text("time,brachialis,biceps_long_head\n0.0,2.0,1.0\n0.5,6.0,3.0\n1.0,4.0,2.0\n")
    out = tmp_path / "step"
    out.mkdir()
    context = RunContext(out_dir=out, inputs={"muscle_forces": forces}, base_dir=tmp_path)
    written = step.run(context, step.Parameters(case="case.toml", line="brachialis"))
    report = json.loads((written["fe_run"] / "report.json").read_text())
    assert np.isclose(report["steps"][-1]["load_N"], 6.0)  # the peak of the brachialis
    assert np.allclose(report["steps"][-1]["reactions_N"]["bottom"], [0, 0, -6.0], atol=1e-6)
    written = step.run(context, step.Parameters(case="case.toml", line="biceps_long_head", time_s=0.9))
    assert np.isclose(json.loads((written["fe_run"] / "report.json").read_text())["steps"][-1]["load_N"], 2.0)


def test_body_load_is_the_weight_of_the_mesh():
    mesh = box(2, 2, 4)
    problem = problem_on(mesh, "neo_hookean", MATERIALS["neo_hookean"])
    load = problem.body_load("weight", [0.0, 0.0, -1.06e-5])  # 1.06 g/cm³ x 9.81 m/s², N/mm³
    assert np.isclose(load.vector[problem.vector_basis.nodal_dofs[2]].sum(), -1.06e-5 * 2000.0)
    assert np.allclose(load.vector[problem.vector_basis.nodal_dofs[:2]], 0.0)


def test_presets_fill_a_material_and_name_their_source():
    from workbench_fe.materials import presets

    for name, preset in presets().items():
        assert preset["source"], name
        material = material_from({"preset": name})
        assert material.model == preset["model"] and material.initial_shear_modulus() > 0
    overridden = material_from({"preset": "zajac_muscle", "parameters": {"T0": 0.35}})
    assert overridden.T0 == 0.35 and overridden.c == presets()["zajac_muscle"]["parameters"]["c"]
    with pytest.raises(ValueError, match="unknown material preset 'rubber'"):
        material_from({"preset": "rubber"})


def test_mesh_takes_the_attachment_patches_of_a_models_action_line(tmp_path):
    """A muscle surface spanning the brachialis' origin and insertion of the upper-limb template:
    ``--model/--line`` put the node sets at those attachments and the fibres run between them."""
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("pytetwild")
    from workbench.model.entities import save_model
    from workbench.model.kinematics import forward_kinematics
    from workbench.model.paths import line_path
    from workbench.model.template import upper_limb

    model, meshes = upper_limb()
    model_path = save_model(model, tmp_path / "arm" / "model.json", meshes=meshes)
    path = line_path(model, forward_kinematics(model), "brachialis")
    origin, insertion = path.points[0].position, path.points[-1].position
    trimesh.creation.cylinder(radius=8.0, segment=[origin, insertion], sections=24).export(tmp_path / "brachialis.ply")
    out = tmp_path / "brachialis.vtu"
    run = workbench("fe", "mesh", tmp_path / "brachialis.ply", "--out", out, "--edge-length", "6", "--model", model_path,
                    "--line", "brachialis", "--patch-radius", "9")
    assert run.returncode == 0, run.stderr
    mesh = read_tet_mesh(out)
    for name, point in (("origin", origin), ("insertion", insertion)):
        assert np.linalg.norm(mesh.points[mesh.node_sets[name]] - point, axis=1).max() <= 9.0 + 1e-9
    axis = (insertion - origin) / np.linalg.norm(insertion - origin)
    assert np.mean(np.abs(mesh.fibres @ axis)) > 0.95
    bad = workbench("fe", "mesh", tmp_path / "brachialis.ply", "--out", tmp_path / "x.vtu", "--model", model_path, "--line", "nope")
    assert bad.returncode == 2 and "model.json: no action line named 'nope'" in bad.stderr
