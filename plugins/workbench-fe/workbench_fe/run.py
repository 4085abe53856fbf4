"""Solve a case into a run folder: ``step_NNN.vtu`` per load step (point data ``displacement``
mm and ``pressure`` MPa; cell data ``cauchy_stress`` MPa (9 components, row-major),
``fibre_stretch``, ``J``), ``report.json`` (``workbench.fe-run/1``: elongation, reactions,
Newton iterations and timings per step) and ``force_elongation.png``.

A step that does not converge still leaves the folder with every converged step and a report
whose ``status`` is ``"failed"`` and names the step; the command then exits 2.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError

RUN_FORMAT = "workbench.fe-run/1"


def _elongation(problem, result, steps: int) -> tuple[float, float]:
    """Mean displacement of the first force load's nodes along its direction (mm), and that
    load's current magnitude (N)."""
    from workbench_fe.solver import ramp_factor

    for load in problem.loads:
        nodes = load.nodes
        if load.vector is None or nodes is None:
            continue
        total = problem.load_total(load)
        magnitude = float(np.linalg.norm(total))
        direction = total / magnitude if magnitude else np.zeros(3)
        elongation = float(result.displacement[nodes].mean(axis=0) @ direction)
        return elongation, magnitude * ramp_factor(result.step, load.ramp, steps)
    return float("nan"), float("nan")


def solve_case(case_path: str | Path, out: str | Path, *, force: bool = False,
               load_magnitudes: dict[str, float] | None = None) -> dict:
    """Solve the case file ``case_path`` into the run folder ``out`` and return its report.

    ``load_magnitudes`` (load name -> N) rescales force loads to those totals, keeping their
    direction (the recipe step's muscle forces)."""
    from workbench.io import atomic_folder, write_json

    from workbench_fe.case import build_problem, load_case
    from workbench_fe.solver import ConvergenceError
    from workbench_fe.volume_mesh import write_tet_mesh

    case, folder = load_case(case_path)
    started = time.perf_counter()
    problem = build_problem(case, folder, source=case_path)
    _rescale(problem, load_magnitudes or {}, case_path)
    setup_seconds = time.perf_counter() - started
    steps, failure = [], None
    with atomic_folder(out, force=force) as tmp:
        def write(result):
            elongation, load = _elongation(problem, result, case.steps)
            write_tet_mesh(problem.tet_mesh, tmp / f"step_{result.step:03d}.vtu",
                           point_data={"displacement": result.displacement, "pressure": result.pressure},
                           cell_data={"cauchy_stress": result.cauchy.reshape(-1, 9), "fibre_stretch": result.fibre_stretch,
                                      "J": result.jacobian})
            steps.append({"step": result.step, "time_s": result.time_s, "load_N": load, "elongation_mm": elongation,
                          "reactions_N": {k: v.tolist() for k, v in result.reactions.items()},
                          "newton_iterations": result.iterations, "relative_residual": result.residual,
                          "seconds": result.seconds,
                          "max_fibre_stretch": float(result.fibre_stretch.max()),
                          "min_fibre_stretch": float(result.fibre_stretch.min())})

        try:
            problem.solve(steps=case.steps, duration_s=case.duration_s, tolerance=case.solver.tolerance,
                          max_iterations=case.solver.max_iterations, max_bisections=case.solver.max_bisections,
                          on_step=write)
        except ConvergenceError as exc:
            failure = str(exc)
        report = {"format": RUN_FORMAT, "case": str(Path(case_path).name), "status": "failed" if failure else "converged",
                  "failure": failure, "nodes": int(len(problem.points)), "tetrahedra": int(problem.mesh.t.shape[1]),
                  "degrees_of_freedom": int(problem.ndof), "setup_seconds": setup_seconds,
                  "solve_seconds": float(sum(s["seconds"] for s in steps)),
                  "newton_iterations": int(sum(s["newton_iterations"] for s in steps)),
                  "linear_solver": _linear_solver_report(problem), "steps": steps}
        write_json(tmp / "report.json", report)
        if steps:
            plot_force_elongation(steps, tmp / "force_elongation.png")
    if failure:
        raise WorkbenchError(f"{failure}; the {len(steps)} converged steps are in {out}", source=case_path)
    return report


def _linear_solver_report(problem) -> dict:
    """What the Newton systems cost: factorisations, GMRES iterations and the seconds of each
    part (assembly: every energy, force and tangent evaluation)."""
    linear = problem.linear_solver
    return {"kind": type(linear).__name__, "factorisations": int(linear.factorisations),
            "krylov_iterations": int(linear.krylov_iterations), "assembly_seconds": float(problem.assembly_seconds),
            "factorising_seconds": float(linear.factorising_seconds), "krylov_seconds": float(linear.krylov_seconds)}


def _rescale(problem, magnitudes: dict[str, float], source) -> None:
    loads = {load.name: load for load in problem.loads if load.vector is not None}
    for name, newtons in magnitudes.items():
        if name not in loads:
            raise WorkbenchError(f"no force load named {name!r} (the case has: {', '.join(loads) or 'none'})", source=source)
        total = np.linalg.norm(problem.load_total(loads[name]))
        if total == 0:
            raise WorkbenchError(f"load {name!r} is zero, so it has no direction to keep", source=source)
        loads[name].vector = loads[name].vector * (float(newtons) / total)


def plot_force_elongation(steps: list[dict], path: Path) -> Path:
    """Load (N) against elongation (mm) over the steps, as PNG (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(5, 3.5), constrained_layout=True)
    axis.plot([0.0] + [s["elongation_mm"] for s in steps], [0.0] + [s["load_N"] for s in steps], "o-")
    axis.set_xlabel("elongation (mm)")
    axis.set_ylabel("load (N)")
    axis.grid(alpha=0.3)
    figure.savefig(path, format="png", dpi=100)
    plt.close(figure)
    return path
