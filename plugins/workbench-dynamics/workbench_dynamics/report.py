"""What a simulation writes: its run folder (CSV tables, a JSON report and a plot).

``trajectory.csv`` -- ``time`` (s) and every coordinate (deg / mm), the simulated motion, in
MOTION.csv form (so it can be replayed or fed to ``inverse-dynamics``); ``reference.csv`` the
target at the same times; ``torques.csv`` -- the generalised forces the controller applied (N mm /
N); ``state.csv`` -- per contact its gap (mm) and normal force (N), and the kinetic, potential
and total energy (J); ``report.json`` -- the options and :func:`~workbench_dynamics.simulate.summarise`;
``muscle_forces.csv`` (with the ``muscles`` controller) -- each action line's force (N);
``tracking.png`` -- tracking error and generalised force over time of the coordinates the target
names (matplotlib, Agg backend: no display needed).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from workbench.io import write_json

from workbench_dynamics.motion import write_table_csv
from workbench_dynamics.simulate import SimulationOptions, SimulationResult

FORMAT = "workbench.simulation/1"


def write_simulation(result: SimulationResult, folder: Path, *, options: SimulationOptions, shown: list[str]) -> None:
    """Write the run folder's files into ``folder`` (see the module docstring)."""
    folder = Path(folder)
    write_table_csv(folder / "trajectory.csv", ["time", *result.names], np.column_stack([result.time, result.values]))
    write_table_csv(folder / "reference.csv", ["time", *result.names], np.column_stack([result.time, result.reference]))
    write_table_csv(folder / "torques.csv", ["time", *result.names], np.column_stack([result.time, result.tau]))
    header, columns = ["time"], [result.time]
    for name in result.contact_gap_mm:
        header += [f"{name}.gap_mm", f"{name}.force_N"]
        columns += [result.contact_gap_mm[name], result.contact_force_n[name]]
    header += ["kinetic_J", "potential_J", "energy_J"]
    columns += [result.kinetic_j, result.potential_j, result.energy_j]
    write_table_csv(folder / "state.csv", header, np.column_stack(columns))
    write_json(folder / "report.json", {"format": FORMAT, "options": asdict(options), "summary": result.summary,
                                        "units": {"time": "s", "angle": "deg", "length": "mm", "torque": "N mm", "energy": "J"}})
    if result.line_forces is not None:
        write_table_csv(folder / "muscle_forces.csv", ["time", *result.line_names], np.column_stack([result.time, result.line_forces]))
    plot_tracking(result, folder / "tracking.png", shown=shown or result.names)


def plot_tracking(result: SimulationResult, path: Path, *, shown: list[str]) -> Path:
    """Tracking error (deg / mm) and generalised force (N mm / N) of ``shown`` over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.io import atomic_path

    figure, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for name in shown:
        index = result.names.index(name)
        top.plot(result.time, result.values[:, index] - result.reference[:, index], label=name)
        bottom.plot(result.time, result.tau[:, index], label=name)
    top.set_ylabel("tracking error (deg or mm)")
    bottom.set_ylabel("generalised force (N mm or N)")
    bottom.set_xlabel("time (s)")
    top.legend(fontsize="small")
    top.grid(alpha=0.3)
    bottom.grid(alpha=0.3)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=100)
    plt.close(figure)
    return path
