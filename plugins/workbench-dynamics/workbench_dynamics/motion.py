"""Motions: MOTION.csv files, their validation and their derivatives.

MOTION.csv (the contract of the dynamics, muscle-force and reaching commands): a header row,
then one row per frame; column ``time`` (s, strictly increasing, at least 4 frames), then any of
the model's coordinates named ``JOINT.parameter`` (degrees for rotations, mm for translations);
coordinates without a column stay at rest.  Velocities and accelerations come from a spline
through each column: by default the interpolating quintic spline (exact for polynomial motions
up to degree 5, e.g. minimum jerk); with ``smoothing`` > 0 scipy's penalised cubic smoothing
spline (``make_smoothing_spline``, ``lam`` = smoothing) for measured, noisy motions.

The CSV readers and writers here are small on purpose: the format is one header and numbers,
and every error must name the file, the row and the column.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError

from workbench_dynamics.multibody import Multibody

MIN_FRAMES = 4


@dataclass
class Motion:
    """A sampled motion: ``time`` (s) and ``values`` (frames x coordinates, deg / mm) in the
    order of ``names``."""

    time: np.ndarray
    names: list[str]
    values: np.ndarray

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]


def read_table_csv(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Header and float rows of a numeric CSV; one-line errors naming the row and column."""
    from workbench.io import read_text

    path = Path(path)
    text = read_text(path)
    rows = [row for row in csv.reader(io.StringIO(text)) if row and not row[0].lstrip().startswith("#")]
    if not rows:
        raise WorkbenchError("empty CSV (needs a header row and frames)", source=path)
    header = [name.strip() for name in rows[0]]
    if len(set(header)) != len(header):
        repeated = next(name for name in header if header.count(name) > 1)
        raise WorkbenchError(f"column {repeated!r} appears twice", source=path)
    values = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise WorkbenchError(f"row {r}: {len(row)} values for {len(header)} columns", source=path)
        for c, cell in enumerate(row):
            try:
                values[r - 2, c] = float(cell)
            except ValueError:
                raise WorkbenchError(f"row {r}, column {header[c]!r}: {cell.strip()!r} is not a number", source=path) from None
            if not math.isfinite(values[r - 2, c]):
                raise WorkbenchError(f"row {r}, column {header[c]!r}: {cell.strip()} is not finite", source=path)
    return header, values


def read_motion(path: str | Path, body: Multibody, *, clamp: bool = False, warn=None) -> Motion:
    """A validated MOTION.csv for ``body`` (see the module docstring).

    Unknown coordinates, a missing or non-increasing ``time``, fewer than 4 frames, NaN and
    values outside the joint limits are one-line errors naming the file; with ``clamp`` values
    outside the limits are clamped and ``warn`` (a callable taking a message) is told.
    """
    path = Path(path)
    header, table = read_table_csv(path)
    if not header or header[0] != "time":
        raise WorkbenchError(f"the first column must be 'time' (s), got {header[0]!r}", source=path)
    unknown = [name for name in header[1:] if name not in body.names]
    if unknown:
        raise WorkbenchError(f"column {unknown[0]!r} is no coordinate of the model (coordinates: {', '.join(body.names)})", source=path)
    if len(table) < MIN_FRAMES:
        raise WorkbenchError(f"{len(table)} frames; a motion needs at least {MIN_FRAMES} to differentiate", source=path)
    time = table[:, 0]
    steps = np.diff(time)
    if (steps <= 0).any():
        row = int(np.flatnonzero(steps <= 0)[0]) + 3
        raise WorkbenchError(f"row {row}: time {time[row - 2]:g} s does not increase (previous {time[row - 3]:g} s)", source=path)
    values = np.tile([c.rest for c in body.coordinates], (len(time), 1))
    for c, name in enumerate(header[1:], start=1):
        values[:, body.names.index(name)] = table[:, c]
    values = _limit(values, body, clamp=clamp, warn=warn, path=path)
    return Motion(time, list(body.names), values)


def _limit(values: np.ndarray, body: Multibody, *, clamp: bool, warn, path: Path) -> np.ndarray:
    if not clamp:
        try:
            body.check_limits(values)
        except WorkbenchError as exc:
            raise WorkbenchError(str(exc), source=path) from None
        return values
    low = np.array([c.min for c in body.coordinates])
    high = np.array([c.max for c in body.coordinates])
    clamped = np.clip(values, low, high)
    changed = np.flatnonzero((clamped != values).any(axis=0))
    if changed.size and warn is not None:
        names = ", ".join(body.names[i] for i in changed)
        warn(f"{path}: clamped to the joint limits: {names} (largest change {np.abs(clamped - values).max():.3g})")
    return clamped


class Trajectory:
    """A motion as a function of time: splines through its columns (see the module docstring);
    calling it gives values (deg / mm) or their ``nu``-th time derivative at ``time`` (s)."""

    def __init__(self, motion: Motion, *, smoothing: float = 0.0):
        from scipy.interpolate import make_interp_spline, make_smoothing_spline

        if smoothing < 0 or not math.isfinite(smoothing):
            raise WorkbenchError(f"--smoothing must be a finite number >= 0, got {smoothing:g}")
        self.motion = motion
        if smoothing > 0:
            splines = [make_smoothing_spline(motion.time, column, lam=smoothing) for column in motion.values.T]
            self._derivatives = [[s.derivative(nu) if nu else s for s in splines] for nu in range(3)]
        else:
            spline = make_interp_spline(motion.time, motion.values, k=min(5, len(motion.time) - 1), axis=0)
            self._derivatives = [[spline.derivative(nu) if nu else spline] for nu in range(3)]

    def __call__(self, time, nu: int = 0) -> np.ndarray:
        """Values at ``time`` (s; clamped to the motion's span), columns in ``motion.names`` order."""
        time = np.clip(time, self.motion.time[0], self.motion.time[-1])
        parts = [spline(time) for spline in self._derivatives[nu]]
        return parts[0] if len(parts) == 1 else np.stack(parts, axis=-1)


def derivatives(motion: Motion, *, smoothing: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values, first and second time derivatives at the motion's frames (deg or mm, per s and
    per s^2), from a spline through each column (see the module docstring)."""
    trajectory = Trajectory(motion, smoothing=smoothing)
    return tuple(trajectory(motion.time, nu) for nu in (0, 1, 2))


def minimum_jerk_profile(tau) -> np.ndarray:
    """The minimum-jerk shape ``10 tau^3 - 15 tau^4 + 6 tau^5`` (Flash & Hogan 1985: zero velocity
    and acceleration at both ends) of ``tau``, clipped to [0, 1]."""
    tau = np.clip(np.asarray(tau, float), 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def minimum_jerk(start, end, duration: float, *, rate_hz: float, delay: float = 0.0, hold: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk profile (Flash & Hogan) from ``start`` to ``end`` (any units) in
    ``duration`` s, sampled at ``rate_hz``, after ``delay`` s at rest and followed by ``hold`` s;
    returns ``(time, values)``."""
    count = int(round((delay + duration + hold) * rate_hz)) + 1
    time = np.arange(count) / rate_hz
    shape = minimum_jerk_profile((time - delay) / duration)
    start, end = np.asarray(start, float), np.asarray(end, float)
    return time, start + np.multiply.outer(shape, end - start)


def write_table_csv(path: str | Path, header: list[str], rows: np.ndarray, *, digits: int = 10) -> Path:
    """Write a numeric CSV atomically (``header`` then one row per line)."""
    return _write_csv(path, header, ([f"{value:.{digits}g}" for value in row] for row in np.atleast_2d(rows)))


def write_rows_csv(path: str | Path, header: list[str], labels: list[str], rows: np.ndarray, *, digits: int = 10) -> Path:
    """Write a CSV atomically whose first column is a label (``header[0]``), the rest numbers."""
    return _write_csv(path, header, ([label, *(f"{value:.{digits}g}" for value in row)] for label, row in zip(labels, np.atleast_2d(rows))))


def _write_csv(path, header, rows) -> Path:
    from workbench.io import write_text

    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return write_text(path, out.getvalue())


def write_motion(path: str | Path, motion: Motion, *, names: list[str] | None = None) -> Path:
    """Write ``motion`` as MOTION.csv (``names``: the columns to write, default all)."""
    names = names or motion.names
    columns = np.column_stack([motion.time] + [motion.column(n) for n in names])
    return write_table_csv(path, ["time", *names], columns)
