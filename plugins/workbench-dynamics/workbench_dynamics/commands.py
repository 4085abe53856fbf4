"""Motion commands: "reach here", "flex the elbow", "hold" -> a sampled motion (seed ch. 6-7).

COMMANDS.toml (``format = "workbench.motion-commands/1"``, optional)::

    rate_hz = 100                          # sampling rate of the motion (Hz)
    effector = "radius:490,117,-752"       # the point a reach moves: BONE:x,y,z (mm of O0 at rest)
    secondary = "rest"                     # IK null-space task: rest | comfort | none
    start = { "UH.theta_u" = -30 }         # starting posture (deg / mm); rest where not given

    [[command]]
    reach = [400.0, 200.0, -600.0]         # effector target (x, y, z) mm in O0
    duration = 2.0                         # s

    [[command]]
    set = { UH.theta_u = -90 }             # coordinates to drive (deg / mm); TOML's dotted keys
    duration = 1.0

    [[command]]
    hold = true
    duration = 0.5

Every command runs from where the previous one ended, along a minimum-jerk profile
``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (Flash & Hogan 1985; zero velocity and acceleration
at both ends): a ``reach`` moves the effector on the straight line to its target, solved by
inverse kinematics frame by frame (:mod:`workbench_dynamics.ik`: limits, cones, the ST
contact); a ``set`` drives the named coordinates while the others hold, the shoulder girdle
following only as far as the scapula must stay on the thorax; a ``hold`` keeps the posture.
The result is a MOTION.csv (:mod:`workbench_dynamics.motion`) and, if asked, an OpenSim
``.mot`` of the same frames.

Units: time s, positions mm in ``O0``, coordinates deg / mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from workbench.errors import WorkbenchError

if TYPE_CHECKING:  # the command models load with the plugin's steps; numpy and Pinocchio when a motion is made
    import numpy as np

    from workbench_dynamics.multibody import Multibody

FORMAT = "workbench.motion-commands/1"
Point3 = Annotated[list[float], Field(min_length=3, max_length=3)]


def _flatten(values: dict, prefix: str = "") -> dict[str, float]:
    """``{"UH": {"theta_u": -90}}`` (TOML's dotted keys) -> ``{"UH.theta_u": -90.0}``."""
    flat: dict[str, float] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat |= _flatten(value, f"{name}.")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number (deg / mm), got {value!r}")
        else:
            flat[name] = float(value)
    return flat


class _Command(BaseModel):
    model_config = ConfigDict(extra="forbid")

    duration: float = Field(gt=0, le=3600, description="s")


class Reach(_Command):
    reach: Point3

    @field_validator("reach")
    @classmethod
    def _finite(cls, value):
        if not all(math.isfinite(v) for v in value):
            raise ValueError(f"reach target must be finite (x, y, z) mm, got {value}")
        return value


class Set(_Command):
    set: dict

    @field_validator("set")
    @classmethod
    def _numbers(cls, value):
        flat = _flatten(value)
        if not flat:
            raise ValueError("set names no coordinate")
        return flat


class Hold(_Command):
    hold: Literal[True]


class CommandList(BaseModel):
    """A validated COMMANDS.toml (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["workbench.motion-commands/1"] = FORMAT
    rate_hz: float = Field(100.0, gt=0, le=10000)
    effector: Optional[str] = None
    secondary: Literal["rest", "comfort", "none"] = "rest"
    start: dict = Field(default_factory=dict)
    command: list[Union[Reach, Set, Hold]] = Field(min_length=1)

    @field_validator("start")
    @classmethod
    def _start(cls, value):
        return _flatten(value)

    @model_validator(mode="after")
    def _effector_for_reach(self):
        if self.effector is None and any(isinstance(c, Reach) for c in self.command):
            raise ValueError("a reach command needs 'effector = \"BONE:x,y,z\"'")
        return self


def load_commands(path: str | Path) -> CommandList:
    """Read and validate COMMANDS.toml; the first problem is one line naming the file and the
    command (``command 2``, counted from 1)."""
    import tomllib

    from workbench.io import read_text

    path = Path(path)
    try:
        document = tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as error:
        raise WorkbenchError(f"not valid TOML: {error}", source=path) from None
    try:
        return CommandList.model_validate(document)
    except ValidationError as error:
        first = error.errors()[0]
        where = list(first["loc"])
        if len(where) >= 2 and where[0] == "command" and isinstance(where[1], int):
            label = f"command {where[1] + 1}" + (f" ({where[3]})" if len(where) > 3 else "")
        else:
            label = ".".join(str(part) for part in where) or "document"
        raise WorkbenchError(f"{label}: {first['msg']}", source=path) from None


@dataclass
class CommandedMotion:
    """Frames of a commanded motion: ``time`` (s), ``values`` (frames x coordinates, deg / mm,
    in ``names`` order), the effector's path (frames x 3 mm, ``O0``; NaN without an effector),
    its targets along the reaches (frames x 3, NaN outside them) and the largest remaining
    distance (mm) of each reach."""

    time: np.ndarray
    names: list[str]
    values: np.ndarray
    effector_path: np.ndarray
    targets: np.ndarray
    reach_misses_mm: list[float]


def run_commands(body: Multibody, commands: CommandList, *, warn=None) -> CommandedMotion:
    """Sample ``commands`` on ``body`` (see the module docstring); ``warn`` is told of every
    reach left out of reach, with its command number and the distance left."""
    import numpy as np

    from workbench_dynamics.ik import InverseKinematics, parse_effector
    from workbench_dynamics.motion import minimum_jerk_profile

    q = body.q_from_values(commands.start)
    body.check_limits(q / body.scales, where="start: ")
    solver = InverseKinematics(body, parse_effector(commands.effector) if commands.effector else None,
                               secondary=commands.secondary)
    q = solver.onto_constraints(q)
    dt = 1.0 / commands.rate_hz
    frames, targets, misses = [q], [np.full(3, np.nan)], []
    for number, command in enumerate(commands.command, start=1):
        count = max(1, round(command.duration / dt))
        profile = minimum_jerk_profile(np.arange(1, count + 1) / count)
        if isinstance(command, Reach):
            begin, _ = solver.position(q)
            worst = 0.0
            for s in profile:
                target = begin + s * (np.asarray(command.reach) - begin)
                q, distance = solver.solve(target, q, tracking=True)
                frames.append(q)
                targets.append(target)
                worst = max(worst, distance)
            misses.append(worst)
            if worst > 0.5 and warn is not None:
                warn(f"command {number} (reach {_point(command.reach)}): out of reach, left {distance:.2f} mm away at its end")
        elif isinstance(command, Set):
            goal = _set_goal(body, q, command.set, number)
            fixed = np.isin(body.names, list(command.set))
            start = q.copy()
            for s in profile:
                q = solver.onto_constraints(start + s * (goal - start), fixed=fixed)
                frames.append(q)
                targets.append(np.full(3, np.nan))
        else:
            frames.extend([q] * count)
            targets.extend([np.full(3, np.nan)] * count)
    values = np.array(frames) / body.scales
    time = np.arange(len(frames)) * dt
    path = np.array([solver.position(f)[0] for f in frames]) if commands.effector else np.full((len(frames), 3), np.nan)
    return CommandedMotion(time, list(body.names), values, path, np.array(targets), misses)


def _set_goal(body: Multibody, q, values: dict[str, float], number: int) -> np.ndarray:
    goal = q.copy()  # rad / m
    for name, value in values.items():
        if name not in body.names:
            raise WorkbenchError(f"command {number}: no coordinate {name!r} in the model (has {', '.join(body.names)})")
        coordinate = body.coordinates[body.names.index(name)]
        if not coordinate.min - 1e-9 <= value <= coordinate.max + 1e-9:
            raise WorkbenchError(f"command {number}: {name} = {value:g} {coordinate.unit} outside its limits [{coordinate.min:g}, {coordinate.max:g}]")
        goal[body.names.index(name)] = value * coordinate.scale
    return goal


def _point(values) -> str:
    return "(" + ", ".join(f"{v:g}" for v in values) + ") mm"


# ----------------------------------------------------------------------------------------------
# OpenSim's motion file
# ----------------------------------------------------------------------------------------------
def write_mot(path: str | Path, body: Multibody, time, values, *, name: str = "workbench motion") -> Path:
    """An OpenSim ``.mot`` (Storage, version 1) of a motion: ``time`` (s) and one column per
    coordinate, named as the ``.osim`` export names coordinates (the parameter's name), in
    degrees for rotations (``inDegrees=yes``) and metres for translations (OpenSim's unit)."""
    import numpy as np

    from workbench.io import write_text

    values = np.atleast_2d(np.asarray(values, float))
    columns = [c.parameter for c in body.coordinates]
    if len(set(columns)) != len(columns):
        raise WorkbenchError("the model's coordinates repeat a parameter name, which the .osim export and .mot cannot tell apart")
    scale = np.array([1.0 if c.rotational else 1e-3 for c in body.coordinates])
    lines = [name, "version=1", f"nRows={len(values)}", f"nColumns={len(columns) + 1}", "inDegrees=yes", "endheader",
             "\t".join(["time", *columns])]
    lines += ["\t".join(f"{v:.10g}" for v in (t, *(row * scale))) for t, row in zip(np.asarray(time, float), values)]
    return write_text(path, "\n".join(lines) + "\n")
