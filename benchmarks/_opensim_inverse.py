"""OpenSim's inverse dynamics of a motion, run by ``bench_dynamics.py`` in an interpreter that has
OpenSim (it cannot share a process with CasADi, and is an optional extra).

    python _opensim_inverse.py MODEL.osim MOTION.npz OUT.json

MOTION.npz: ``names`` (OpenSim coordinate names), ``q`` (rad or m), ``qd``, ``qdd`` (frames x
coordinates).  OUT.json: ``tau`` (N m or N, frames x coordinates in ``names`` order) and the
solver's time per frame (s) -- alone, and with setting the state and realising it (what a
loop over a motion costs) -- from ``InverseDynamicsSolver.solve(state, udot)`` -- the call a
user's script makes per frame, with the model's muscles excluded (as the ID tool's default).
"""

import json
import sys
import time

import numpy as np
import opensim as osim


def mobility_order(model, state, coordinates):
    """Coordinate names in the order of the system's mobilities (the order of ``udot`` and of
    the solver's result), found by setting each coordinate's speed and reading ``state.getU()``."""
    size = state.getNU()
    order = [None] * size
    for index in range(coordinates.getSize()):
        coordinate = coordinates.get(index)
        coordinate.setSpeedValue(state, 1.0)
        u = state.getU()
        hits = [i for i in range(size) if u.get(i) != 0.0]
        coordinate.setSpeedValue(state, 0.0)
        order[hits[0]] = coordinate.getName()
    return order


def main(model_path, motion_path, out_path):
    motion = np.load(motion_path)
    names = [str(n) for n in motion["names"]]
    model = osim.Model(model_path)
    forces = model.getForceSet()
    for index in range(forces.getSize()):  # as the ID tool's "exclude muscles": joint torques alone
        forces.get(index).set_appliesForce(False)
    state = model.initSystem()
    coordinates = model.getCoordinateSet()
    for index in range(coordinates.getSize()):  # the export clamps coordinates; ID must not
        coordinates.get(index).setClamped(state, False)
    order = mobility_order(model, state, coordinates)
    solver = osim.InverseDynamicsSolver(model)
    tau = np.zeros_like(motion["q"])
    udot = osim.Vector(len(order), 0.0)
    best = whole = float("inf")
    for _ in range(3):  # best of three passes: the first one pays for warming up
        elapsed = 0.0
        began = time.perf_counter()
        for frame in range(len(motion["q"])):
            for name, q, qd in zip(names, motion["q"][frame], motion["qd"][frame]):
                coordinate = coordinates.get(name)
                coordinate.setValue(state, float(q), False)
                coordinate.setSpeedValue(state, float(qd))
            model.realizeVelocity(state)
            for name, qdd in zip(names, motion["qdd"][frame]):
                udot.set(order.index(name), float(qdd))
            start = time.perf_counter()
            result = solver.solve(state, udot)
            elapsed += time.perf_counter() - start
            tau[frame] = [result.get(order.index(name)) for name in names]
        best = min(best, elapsed / len(motion["q"]))
        whole = min(whole, (time.perf_counter() - began) / len(motion["q"]))
    json.dump({"tau": tau.tolist(), "seconds_per_frame": best, "seconds_per_frame_with_state": whole}, open(out_path, "w"))


if __name__ == "__main__":
    main(*sys.argv[1:4])
