"""Static optimisation of the upper-limb template against OpenSim's, in one run.

    python benchmarks/bench_muscle_forces.py [--opensim-python PATH] [--repeats 5] [--skip-dynamic]

The elbow flexion of ``bench_dynamics.py`` (-10 -> -100 deg in 1 s, 101 frames) with 2 kg at the
wrist, 34 action lines, criterion sum (F/F_max)^2, two problems:

* "elbow alone": ``static_optimization(..., coordinates=["UH.theta_u"])``;
* "all 11 coordinates" (the issue's "10 DOF x 34 lines" case; the template has 11): every
  coordinate balanced, the girdle's with residuals (stage 1) where the lines cannot.

Ours: DAQP (the default), best of ``--repeats`` runs after a warm-up, per frame: the moment arms
of all frames (wrapped paths, Pinocchio), the solve (both stages and the KKT check) and the whole
``static_optimization`` call (inverse dynamics included); the largest force difference from the
reference solver (BVLS + Clarabel through qpsolvers, % of F_max).
OpenSim 4.6 (its own interpreter, ``--opensim-python`` or ``$WORKBENCH_OPENSIM_PYTHON``):
AnalyzeTool + StaticOptimization on the exported ``.osim``, the problem's other coordinates
locked, the muscles as ideal force generators on the same (wrapped) paths, a reserve actuator
(1 N m) on each free coordinate -- ``_opensim_static.py``; its seconds per frame, the ratio
OpenSim / ours (whole call) and the largest force difference (% of F_max).

Then (unless ``--skip-dynamic``) the dynamic optimisation (CasADi + IPOPT) of the seed's 1-DOF
elbow -- biceps long head, brachialis, brachioradialis; UH.theta_u -45 -> -135 deg in 1 s,
minimum jerk -- with 2 kg and with the seed's 10 kg at the wrist, 21 nodes: wall time, IPOPT
iterations, largest tracking error (deg), largest reserve (N mm) and the largest force difference
from the static optimisation with force-length at the same nodes (% of its peak).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench_dynamics import WRIST, motions, template_model
from workbench.model.export import osim_document
from workbench_dynamics.multibody import build_multibody, merge_point_mass
from workbench_muscle_forces.static import static_optimization

HERE = Path(__file__).resolve().parent


def write_mot(path: Path, body, motion) -> Path:
    """An OpenSim motion file (degrees) of ``motion``, coordinates by their OpenSim names."""
    names = [c.parameter for c in body.coordinates]
    lines = ["name=motion", "version=1", f"nRows={len(motion.time)}", f"nColumns={len(names) + 1}", "inDegrees=yes", "endheader",
             "\t".join(["time", *names])]
    lines += ["\t".join(f"{v:.10g}" for v in [t, *row]) for t, row in zip(motion.time, motion.values)]
    path.write_text("\n".join(lines) + "\n")
    return path


def opensim_static(python: str, model, body, motion, free: str, folder: Path) -> dict:
    osim_document(model).write(folder / "arm.osim")
    write_mot(folder / "motion.mot", body, motion)
    subprocess.run([python, str(HERE / "_opensim_static.py"), str(folder / "arm.osim"), str(folder / "motion.mot"), free, str(folder)],
                   check=True, capture_output=True)
    return json.loads((folder / "forces.json").read_text())


def loaded_flexion():
    model, _ = template_model()
    loaded = merge_point_mass(model, "radius", WRIST, 2.0)
    body = build_multibody(loaded)
    return loaded, body, motions(body)["elbow flexion"][0]


def difference_percent(ours, theirs) -> float:
    """Largest |F_ours - F_OpenSim| over lines and frames, % of the line's F_max."""
    worst = 0.0
    for index, name in enumerate(ours.lines):
        column = np.asarray(theirs["forces"])[:, theirs["names"].index(name)]
        mine = np.interp(theirs["time"], ours.time, ours.forces[:, index])
        worst = max(worst, float(np.abs(column - mine).max() / ours.max_forces[index]))
    return worst * 100


#: the problems timed: label, the balanced coordinates (None: all), OpenSim's free coordinates
PROBLEMS = (("elbow alone", ["UH.theta_u"], "theta_u"), ("all 11 coordinates", None, "all"))


def best_run(body, motion, coordinates, repeats: int):
    """The fastest of ``repeats`` runs (after one to warm up imports and caches)."""
    static_optimization(body, motion, coordinates=coordinates)
    return min((static_optimization(body, motion, coordinates=coordinates) for _ in range(repeats)), key=lambda r: sum(r.seconds.values()))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--opensim-python", default=os.environ.get("WORKBENCH_OPENSIM_PYTHON"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-dynamic", action="store_true", help="only the static optimisation")
    args = parser.parse_args()
    model, body, motion = loaded_flexion()
    frames = len(motion.time)
    print(f"machine: {os.cpu_count()} cores, load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}; "
          f"elbow flexion with 2 kg, {frames} frames, 34 action lines; ms per frame, best of {args.repeats}")
    print(f"{'problem':20} {'moment arms':>11} {'solve':>7} {'whole':>7} {'KKT max':>9} {'vs Clarabel %':>13} "
          f"{'OpenSim':>8} {'ratio':>6} {'vs OpenSim %':>12}")
    for label, coordinates, free in PROBLEMS:
        result = best_run(body, motion, coordinates, args.repeats)
        reference = static_optimization(body, motion, coordinates=coordinates, solver="clarabel")
        per_frame = {phase: seconds / frames * 1e3 for phase, seconds in result.seconds.items()}
        whole = sum(per_frame.values())
        row = (f"{label:20} {per_frame['moment arms']:11.3f} {per_frame['solve']:7.3f} {whole:7.3f} {result.kkt.max():9.1e} "
               f"{np.abs(result.normalised - reference.normalised).max() * 100:13.1e}")
        if args.opensim_python:
            with tempfile.TemporaryDirectory() as folder:
                theirs = opensim_static(args.opensim_python, model, body, motion, free, Path(folder))
            opensim_ms = theirs["seconds_per_frame"] * 1e3
            row += f" {opensim_ms:8.1f} {opensim_ms / whole:6.0f} {difference_percent(result, theirs):12.3f}"
        print(row)
    if not args.skip_dynamic:
        dynamic_elbow()


def dynamic_elbow():
    from workbench.model.template import upper_limb
    from workbench_dynamics.motion import Motion, minimum_jerk
    from workbench_dynamics.multibody import PointLoad
    from workbench_muscle_forces.dynamic import dynamic_optimization

    three = ["biceps_long_head", "brachialis", "brachioradialis"]
    model, files = upper_limb()
    stamp, values = minimum_jerk([-45.0], [-135.0], 1.0, rate_hz=100)
    print(f"\ndynamic optimisation, 1-DOF elbow, {', '.join(three)}; -45 -> -135 deg in 1 s, 21 nodes")
    print(f"{'load':>5} {'wall s':>7} {'iterations':>10} {'track max deg':>13} {'reserve max N mm':>16} {'|F - F_static| % peak':>22}")
    for kg in (2.0, 10.0):
        body = build_multibody(model, density_kg_m3=1100, meshes={b.name: files[b.mesh] for b in model.bones},
                               loads=[PointLoad(kg, "radius", WRIST)])
        began = time.perf_counter()
        result = dynamic_optimization(body, Motion(stamp, ["UH.theta_u"], values), lines=three, nodes=21)
        report = result.report
        print(f"{kg:5.0f} {time.perf_counter() - began:7.1f} {report['iterations']:10d} {max(report['tracking_error_max'].values()):13.3f} "
              f"{max(report['reserve_max'].values()):16.1f} {max(report['static_difference_percent_of_peak'].values()):22.1f}")


if __name__ == "__main__":
    sys.exit(main())
