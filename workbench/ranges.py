"""The numbers the workbench accepts: one :class:`Range` per option, checked in one place.

A range is finite by definition (NaN and infinity are always refused), may be bounded below
and above (open or closed), and may ask for an integer (``True`` is never taken for 1).  The
same range serves a command-line option (:func:`workbench.cli.common.number_option` shows it in
``--help``), a recipe parameter (:meth:`Range.type`, a pydantic type) and a library function
(:meth:`Range.check`), so the three never disagree.  Every refusal is one line naming the
option and the allowed range::

    --smooth must be a number of iterations in [0, 1000], got -5
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

from workbench.errors import WorkbenchError, plain


@dataclass(frozen=True)
class Range:
    """The allowed values of one number.

    Parameters
    ----------
    noun : str
        What the number is, with its article and unit: ``"a number of mm"``.
    low, high : float, optional
        Bounds (``None``: unbounded on that side).
    low_open, high_open : bool
        Exclude the bound itself (``(0, 1]`` is ``low=0, low_open=True, high=1``).
    integer : bool
        Only whole numbers.
    """

    noun: str = "a number"
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False

    def interval(self) -> str:
        """The bounds as text: ``in [0, 1)``, ``> 0``, ``<= 1000`` or ``finite``."""
        if self.low is not None and self.high is not None:
            return f"in {'(' if self.low_open else '['}{_bound(self.low)}, {_bound(self.high)}{')' if self.high_open else ']'}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {_bound(self.low)}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {_bound(self.high)}"
        return "finite"

    def describe(self) -> str:
        """What ``--help`` shows: ``a number of mm in (0, 1000]``."""
        return f"{self.noun} {self.interval()}"

    def contains(self, value: float) -> bool:
        """True for a finite ``value`` within the bounds (and whole, for an integer range)."""
        if not math.isfinite(value) or (self.integer and value != int(value)):
            return False
        above = self.low is None or (value > self.low if self.low_open else value >= self.low)
        below = self.high is None or (value < self.high if self.high_open else value <= self.high)
        return above and below

    def check(self, value, *, name: str, source=None) -> float | int:
        """``value`` as a float (an int for an integer range), or a one-line :class:`WorkbenchError`
        ``<name> must be <noun> <interval>, got <value>`` (naming ``source`` when given)."""
        accepted = self._accepted(value)
        if accepted is None:
            raise WorkbenchError(f"{name} {self._refusal(value)}", source=source)
        return accepted

    def type(self):
        """A pydantic type (for recipe parameters) that accepts what :meth:`check` accepts; the
        error reads ``must be <noun> <interval>, got <value>`` after the parameter's name."""
        from pydantic import BeforeValidator

        def validate(value):
            accepted = self._accepted(value)
            if accepted is None:
                raise ValueError(self._refusal(value))
            return accepted

        return Annotated[int if self.integer else float, BeforeValidator(validate)]

    def _accepted(self, value) -> float | int | None:
        """``value`` as the range's number type, or ``None`` when the range refuses it."""
        number = _as_number(value)
        if number is None or not self.contains(number):
            return None
        return int(number) if self.integer else number

    def _refusal(self, value) -> str:
        return f"must be {self.describe()}, got {plain(value)}"


def _bound(value: float) -> str:
    """A bound as text: whole numbers exactly (``4294967295``), others briefly (``0.5``, ``1e+09``)."""
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e12 else f"{value:g}"


def _as_number(value) -> float | None:
    """A float for a real number (numpy scalars included), ``None`` for anything else --
    ``True``/``False``, strings and containers are not numbers."""
    dtype = getattr(value, "dtype", None)
    if isinstance(value, bool) or (dtype is not None and dtype.kind == "b"):
        return None
    if isinstance(value, (int, float)) or (dtype is not None and dtype.kind in "iuf" and getattr(value, "ndim", 1) == 0):
        try:
            return float(value)
        except OverflowError:  # an integer beyond any float
            return None
    return None


# ----------------------------------------------------------------------------------------------
# the ranges of the workbench's options (command line, recipes and library share them)
# ----------------------------------------------------------------------------------------------
#: a random seed: numpy's generators take 32 bits
SEED = Range("an integer seed", 0, 2**32 - 1, integer=True)
#: a voxel size or grid step in mm: 1 nm to 1 m
VOXEL_MM = Range("a number of mm", 0, 1000, low_open=True)
#: a distance in mm (a patch radius, a residual threshold): positive, at most 10 m
DISTANCE_MM = Range("a number of mm", 0, 10_000, low_open=True)
#: remeshing edge length in mm (0: raw mesh); the structure's size bounds it further
EDGE_LENGTH_MM = Range("a number of mm", 0, 10_000)
#: Taubin smoothing iterations
SMOOTH_ITERATIONS = Range("a number of iterations", 0, 1000, integer=True)
#: the fraction of inlier landmarks held out to check an intensity refinement
HOLDOUT = Range("a fraction of the inlier landmarks", 0, 1, high_open=True)
#: the false-alarm level of the landmark outlier test
OUTLIER_ALPHA = Range("a probability", 0, 0.5, low_open=True)
#: a median filter's radius in pixels (the window is 2 radius + 1 wide)
MEDIAN_RADIUS_PX = Range("a number of pixels", 1, 50, integer=True)
#: a Gaussian sigma in mm (0: no smoothing)
SIGMA_MM = Range("a number of mm", 0, 1000)
#: iterations of edge-preserving diffusion
DIFFUSION_ITERATIONS = Range("a number of iterations", 0, 1000, integer=True)
#: a downsampling factor along one axis
DOWNSAMPLE_FACTOR = Range("a factor", 1, 1000)
#: an intensity window width and level (any unit of the image)
WINDOW = Range("a window width", 0, 1e9, low_open=True)
LEVEL = Range("a level", -1e9, 1e9)
#: a slice number (0 is the first)
SLICE_INDEX = Range("a slice number", 0, 10**6, integer=True)
#: a joint parameter value (degrees or mm) before its own limits are checked
JOINT_VALUE = Range("a number", -1e6, 1e6)
#: a density filling a mesh (bone ~1100-1900, steel 7850)
DENSITY_KG_M3 = Range("a density in kg/m^3", 0, 1e5, low_open=True)
