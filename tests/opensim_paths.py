"""OpenSim's muscle path lengths and moment arms of an ``.osim`` model at given poses.

Run by ``tests/test_wrapping.py`` with an interpreter that has the ``opensim`` wheel
(``WORKBENCH_OPENSIM_PYTHON``), so the workbench's own environment needs no OpenSim::

    python opensim_paths.py MODEL.osim REQUEST.json OUT.json

REQUEST.json: ``{"lines": [muscle names], "coordinates": [coordinate names],
"poses": [{coordinate: radians}, ...]}`` (coordinates a pose leaves out are at their default).
OUT.json: per pose, ``{"length_m": {line: m}, "moment_arm_m": {line: {coordinate: m}},
"length_slope_m": {line: {coordinate: m}}}`` -- ``GeometryPath::getLength``,
``PathActuator::computeMomentArm`` and OpenSim's own ``-dL/dq`` by central differences of its
lengths (step ``STEP_RAD``), which shows where OpenSim's wrapping is not stationary in its
tangent points (its moment arm and its length slope then disagree).  Imports nothing from the
workbench.
"""

import json
import sys

STEP_RAD = 1e-5


def measure(osim: str, request: dict) -> list[dict]:
    import opensim

    model = opensim.Model(osim)
    state = model.initSystem()
    coordinates = model.getCoordinateSet()
    muscles = model.getMuscles()
    def lengths(pose):
        for i in range(coordinates.getSize()):
            coordinate = coordinates.get(i)
            coordinate.setValue(state, pose.get(coordinate.getName(), coordinate.getDefaultValue()), False)
        model.realizePosition(state)
        return {line: muscles.get(line).getGeometryPath().getLength(state) for line in request["lines"]}

    def slopes(pose, name):
        value = pose.get(name, coordinates.get(name).getDefaultValue())
        above, below = lengths({**pose, name: value + STEP_RAD}), lengths({**pose, name: value - STEP_RAD})
        return {line: -(above[line] - below[line]) / (2 * STEP_RAD) for line in request["lines"]}

    results = []
    for pose in request["poses"]:
        slope = {name: slopes(pose, name) for name in request["coordinates"]}
        length = lengths(pose)
        arms = {line: {name: muscles.get(line).computeMomentArm(state, coordinates.get(name)) for name in request["coordinates"]}
                for line in request["lines"]}
        results.append({"length_m": length, "moment_arm_m": arms,
                        "length_slope_m": {line: {name: slope[name][line] for name in request["coordinates"]} for line in request["lines"]}})
    return results


if __name__ == "__main__":
    osim, request, out = sys.argv[1:4]
    with open(request, encoding="utf-8") as file:
        data = json.load(file)
    with open(out, "w", encoding="utf-8") as file:
        json.dump(measure(osim, data), file)
