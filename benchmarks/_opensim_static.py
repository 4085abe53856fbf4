"""OpenSim's static optimisation of a motion, run by ``bench_muscle_forces.py`` in an interpreter
that has OpenSim (not in the workbench's process: OpenSim and CasADi cannot share one).

    python _opensim_static.py MODEL.osim MOTION.mot FREE OUT_DIR

FREE: one coordinate (every other locked, so OpenSim balances that one alone) or ``all``; muscles
become ideal force generators on their paths (PathActuators, F = a F_max, 0 <= a <= 1), the
criterion ``sum a^2``; one reserve actuator on each free coordinate, of optimal force 1 N m, so
it carries mostly what the muscles cannot (a penalty: a residual of 1 N m costs as much as one
line at full force).  Writes OUT_DIR/forces.json: times, muscle names, forces (N), the seconds
per frame of the analysis.
"""

import json
import sys
import time
from pathlib import Path

import opensim as osim


def _ideal_actuators(model):
    """Replace every muscle by a PathActuator on the same path (wraps included) with optimal
    force F_max and control in [0, 1]: an ideal force generator, whose SO cost is (F / F_max)^2.
    (Thelen's muscles clamp activation at >= 0.01 even with muscle physiology off.)"""
    forces = model.updForceSet()
    muscles = [osim.Muscle.safeDownCast(forces.get(i)) for i in range(forces.getSize())]
    for muscle in [m for m in muscles if m is not None]:
        actuator = osim.PathActuator()
        actuator.setName(muscle.getName())
        actuator.set_path(muscle.get_path())
        actuator.setOptimalForce(muscle.getMaxIsometricForce())
        actuator.setMinControl(0.0)
        actuator.setMaxControl(1.0)
        forces.remove(forces.getIndex(muscle.getName()))
        model.addForce(actuator)


def main(model_path, motion_path, free, out_dir):
    out_dir = Path(out_dir)
    model = osim.Model(model_path)
    coordinates = model.getCoordinateSet()
    names = [coordinates.get(index).getName() for index in range(coordinates.getSize())]
    chosen = names if free == "all" else [free]
    for index in range(coordinates.getSize()):
        coordinate = coordinates.get(index)
        coordinate.set_locked(coordinate.getName() not in chosen)
        coordinate.set_clamped(False)
    _ideal_actuators(model)
    for name in chosen:
        reserve = osim.CoordinateActuator(name)
        reserve.setName(f"reserve_{name}")
        reserve.setOptimalForce(1.0)
        reserve.setMinControl(-1e6)
        reserve.setMaxControl(1e6)
        model.addForce(reserve)
    motion = osim.Storage(motion_path)
    start, end = motion.getFirstTime(), motion.getLastTime()
    model.printToXML(str(out_dir / "model_with_reserve.osim"))
    analysis = osim.StaticOptimization()
    analysis.setStartTime(start)
    analysis.setEndTime(end)
    analysis.setUseMusclePhysiology(False)
    analysis.setActivationExponent(2)
    analysis.setConvergenceCriterion(1e-10)
    analysis.setMaxIterations(1000)
    setup = osim.AnalyzeTool()
    setup.setName("so")
    setup.setModelFilename(str(out_dir / "model_with_reserve.osim"))
    setup.setCoordinatesFileName(str(motion_path))
    setup.setLowpassCutoffFrequency(-1)
    setup.setInitialTime(start)
    setup.setFinalTime(end)
    setup.setResultsDir(str(out_dir))
    setup.getAnalysisSet().cloneAndAppend(analysis)
    setup.printToXML(str(out_dir / "setup.xml"))
    tool = osim.AnalyzeTool(str(out_dir / "setup.xml"))  # loads the model and the motion (opensim-core #2426)
    began = time.perf_counter()
    tool.run()
    elapsed = time.perf_counter() - began
    forces = osim.Storage(str(out_dir / "so_StaticOptimization_force.sto"))
    labels = [forces.getColumnLabels().get(i) for i in range(forces.getColumnLabels().getSize())]
    rows, times = [], []
    for row in range(forces.getSize()):
        vector = forces.getStateVector(row)
        times.append(vector.getTime())
        data = vector.getData()
        rows.append([data.get(i) for i in range(data.getSize())])
    json.dump({"time": times, "names": labels[1:], "forces": rows, "seconds_per_frame": elapsed / max(1, len(times))},
              open(out_dir / "forces.json", "w"))


if __name__ == "__main__":
    main(*sys.argv[1:5])
