"""Zajac's musculotendon model (Zajac 1989; seed §3.3.2, eq. 3.18-3.28, §5.4.1, eq. 5.13-5.17).

A Hill-type fibre (contractile element in parallel with a passive elastic element) in pennation
with an elastic tendon (seed Fig. 3.17).  Pure numpy; the curves that the dynamic optimisation
also needs take an ``xp`` namespace (numpy by default; CasADi's functions through
:mod:`.dynamic`) so that one formula serves both.

Quantities and units (all per action line; no frame -- lengths are along the line's path):

* ``l_MT`` musculotendon (path) length, mm; ``v_MT`` its rate, mm/s (positive = lengthening);
* ``l_M`` fibre length, mm; ``alpha`` pennation, rad; the fibres keep their thickness
  ``h = l_0^M sin alpha_0`` (mm), so ``l_M sin alpha = h`` and ``l_MT = l_T + l_M cos alpha``;
* normalised fibre length ``l~ = l_M / l_0^M``, velocity ``v~ = v_M / (v_max l_0^M)`` (v_max in
  optimal lengths per second; negative = shortening), tendon strain ``eps = l_T / l_0^T - 1``;
* forces N; ``a`` activation and ``u`` excitation, dimensionless in ``[a_min, 1]``.

The curves (normalised by ``F_max = k PCSA``):

* active force-length ``f_L(l~) = exp(-(2.727 ln l~)^2)`` -- the seed's eq. 3.19 (Kaufman 89,
  architecture index 1): ``f_L(1) = 1``, half force at ``l~ = 0.737`` and ``1.357``;
* passive force-length ``f_PE(l~) = (exp(k_PE (l~ - 1) / e_0) - 1) / (exp(k_PE) - 1)`` above
  ``l~ = 1``, 0 below (Thelen 2003, OpenSim's defaults ``k_PE = 4``, ``e_0 = 0.6``; the seed
  gives no passive curve);
* force-velocity: Hill's hyperbola ``f_V = (1 + v~) / (1 - v~ / A)`` when shortening (``A =
  0.25``, ``f_V(-1) = 0``), ``f_V = 1 + (F_len - 1) v~ / (v~ + c)`` when lengthening (``F_len =
  1.8``, ``c = (F_len - 1) A / (1 + A)`` so that the slope is continuous at ``v~ = 0``); both
  inverted in closed form (:func:`inverse_force_velocity`, the seed's eq. 3.27);
* tendon: linear above slack, ``f_T(eps) = max(eps, 0) / eps_0`` -- the seed's eq. 3.22,
  ``k^T = P_0 / (eps_0 l_0^T)``, ``eps_0 = 0.033`` (Zajac);
* activation dynamics ``da/dt = (u - a) (u / tau_rise + (1 - u) / tau_fall)`` (Zajac 89 as used
  by Pandy 90 and the seed's eq. 5.17): at ``u = 1`` it is the seed's eq. 3.25 ``(1 - a) /
  tau_rise``; at the lowest excitation ``u = a_min`` it is ``(a_min - a)(a_min / tau_rise + (1 -
  a_min) / tau_fall) ~ (a_min - a) / tau_fall``.  (Eq. 5.17 as printed adds ``a_min / tau_fall``
  to the deactivation term, so that ``a = u`` is not an equilibrium; this is the form it
  derives from.)  ``tau_rise = 15 ms``, ``tau_fall = 50 ms``, ``a_min = 0.01`` (OpenSim's
  Thelen 2003 defaults; the seed gives none).

Tendon force ``F_T = F_max (a f_L(l~) f_V(v~) + f_PE(l~)) cos alpha`` (seed eq. 3.23, 3.26) for
the rigid tendon (``l_T = l_0^T``); the compliant tendon adds the equilibrium ``F_max f_T(eps) =
F_max (a f_L f_V + f_PE) cos alpha`` (:func:`tendon_equilibrium_residual`), solved for the fibre
velocity (:func:`compliant_fibre_velocity`, the seed's eq. 3.27-3.28) or, isometric, for the fibre
length (:func:`equilibrium_fibre_length`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.errors import WorkbenchError

#: the seed's eq. 3.19 (architecture index 1): f_L = exp(-(C ln l~)^2)
FORCE_LENGTH_SHAPE = 2.727
#: passive curve (Thelen 2003 / OpenSim): shape factor and the fibre strain at F_max
PASSIVE_SHAPE = 4.0
PASSIVE_STRAIN_AT_MAX = 0.6
#: Hill's a / F_0 of the shortening hyperbola, and the lengthening asymptote F_len (x F_max)
HILL_CURVATURE = 0.25
LENGTHENING_ASYMPTOTE = 1.8
LENGTHENING_CURVATURE = (LENGTHENING_ASYMPTOTE - 1.0) * HILL_CURVATURE / (1.0 + HILL_CURVATURE)
#: activation dynamics (s) and the lowest activation (OpenSim Thelen 2003 defaults)
TAU_RISE_S = 0.015
TAU_FALL_S = 0.050
MINIMUM_ACTIVATION = 0.01


@dataclass(frozen=True)
class MusculotendonParameters:
    """One action line's musculotendon parameters.

    Attributes
    ----------
    name : str
        The action line.
    max_isometric_force_n : float
        ``F_max = k PCSA`` (N), the force of the fully active fibres at optimal length.
    optimal_fibre_length_mm : float
        ``l_0^M`` (mm).
    tendon_slack_length_mm : float
        ``l_0^T`` (mm).
    pennation_deg : float
        Pennation ``alpha_0`` at optimal fibre length (deg).
    max_contraction_velocity : float
        ``v_max`` (optimal fibre lengths per second).
    tendon_strain_at_max : float
        ``eps_0``, tendon strain at ``F_max`` (dimensionless).
    """

    name: str
    max_isometric_force_n: float
    optimal_fibre_length_mm: float
    tendon_slack_length_mm: float
    pennation_deg: float = 0.0
    max_contraction_velocity: float = 10.0
    tendon_strain_at_max: float = 0.033

    @property
    def thickness_mm(self) -> float:
        """``h = l_0^M sin alpha_0`` (mm), constant as the fibre shortens."""
        return self.optimal_fibre_length_mm * math.sin(math.radians(self.pennation_deg))


def line_parameters(model, names: list[str], *, strength_mpa: float | None = None) -> list[MusculotendonParameters]:
    """The parameters of the action lines ``names`` from the model (their ``musculotendon``
    entries, defaults where unset -- :func:`workbench.model.export.musculotendon_lengths`), ``F_max
    = k PCSA`` with ``k`` the muscle's strength or ``strength_mpa`` (MPa).

    A line without PCSA, or whose tendon slack length is not shorter than its path at the rest
    posture (the fibres would have no length there), is a one-line error naming it.
    """
    from workbench.model.export import max_isometric_force, musculotendon_lengths
    from workbench.model.kinematics import forward_kinematics
    from workbench.model.paths import line_path

    posture = forward_kinematics(model)
    result = []
    for name in names:
        line = model.action_line(name)
        force = max_isometric_force(model, name)
        if force is None:
            raise WorkbenchError(f"action line {name!r}: has no PCSA, so no maximal force (set pcsa_cm2)")
        if strength_mpa is not None:
            force *= strength_mpa / model.muscle_of(name).strength_mpa
        fibre, tendon = musculotendon_lengths(model, name, posture)
        rest = line_path(model, posture, name).length_mm
        if tendon >= rest:
            raise WorkbenchError(f"action line {name!r}: tendon slack length {tendon:.4g} mm is not shorter than its path "
                                 f"at the rest posture ({rest:.4g} mm)")
        stored = line.musculotendon
        extra = {} if stored is None else {"pennation_deg": stored.pennation_deg, "max_contraction_velocity": stored.max_contraction_velocity,
                                           "tendon_strain_at_max": stored.tendon_strain_at_max}
        result.append(MusculotendonParameters(name, force, fibre, tendon, **extra))
    return result


# ----------------------------------------------------------------------------------------------
# the normalised curves (xp: numpy, or a namespace with exp, log, fmax, where as CasADi's)
# ----------------------------------------------------------------------------------------------
def active_force_length(length, xp=np):
    """``f_L(l~)`` (dimensionless) of the normalised fibre length ``l~ > 0`` (seed eq. 3.19)."""
    return xp.exp(-(FORCE_LENGTH_SHAPE * xp.log(length)) ** 2)


def passive_force_length(length, xp=np):
    """``f_PE(l~)`` (dimensionless): 0 up to ``l~ = 1``, 1 at ``l~ = 1 + e_0`` (Thelen 2003)."""
    stretch = xp.fmax(length - 1.0, 0.0)
    return (xp.exp(PASSIVE_SHAPE * stretch / PASSIVE_STRAIN_AT_MAX) - 1.0) / (math.exp(PASSIVE_SHAPE) - 1.0)


def force_velocity(velocity, xp=np):
    """``f_V(v~)`` (dimensionless) of the normalised fibre velocity ``v~`` (negative =
    shortening; ``f_V(0) = 1``, ``f_V(-1) = 0``, ``f_V -> F_len`` lengthening fast)."""
    slower, faster = xp.fmin(velocity, 0.0), xp.fmax(velocity, 0.0)  # each branch on its own side
    shortening = xp.fmax(1.0 + slower, 0.0) / (1.0 - slower / HILL_CURVATURE)
    lengthening = 1.0 + (LENGTHENING_ASYMPTOTE - 1.0) * faster / (faster + LENGTHENING_CURVATURE)
    return xp.where(velocity < 0, shortening, lengthening)


def inverse_force_velocity(factor):
    """``v~`` with ``f_V(v~) = factor`` (numpy), for ``0 <= factor < F_len`` (the seed's eq. 3.27)."""
    factor = np.asarray(factor, float)
    below, above = np.minimum(factor, 1.0), np.clip(factor, 1.0, None)
    shortening = HILL_CURVATURE * (below - 1.0) / (HILL_CURVATURE + below)
    with np.errstate(divide="ignore"):
        lengthening = LENGTHENING_CURVATURE * (above - 1.0) / (LENGTHENING_ASYMPTOTE - above)
    return np.where(factor < 1.0, shortening, lengthening)


def tendon_force_length(strain, strain_at_max, xp=np):
    """``f_T(eps)`` (dimensionless): the linear tendon of the seed's eq. 3.22, slack below 0."""
    return xp.fmax(strain, 0.0) / strain_at_max


def activation_rate(excitation, activation, tau_rise: float = TAU_RISE_S, tau_fall: float = TAU_FALL_S):
    """``da/dt`` (1/s) of activation ``a`` under excitation ``u`` (see the module docstring;
    plain arithmetic, so CasADi expressions pass too)."""
    return (excitation - activation) * (excitation / tau_rise + (1.0 - excitation) / tau_fall)


# ----------------------------------------------------------------------------------------------
# the musculotendon unit
# ----------------------------------------------------------------------------------------------
def fibre_geometry(parameters: MusculotendonParameters, fibre_along_mm, xp=np):
    """``(l_M mm, cos alpha)`` of a fibre whose projection on the line is ``fibre_along_mm``
    (``l_M cos alpha``, mm), at constant thickness."""
    fibre = xp.sqrt(parameters.thickness_mm**2 + fibre_along_mm**2)
    return fibre, fibre_along_mm / fibre


def rigid_tendon_force(parameters: MusculotendonParameters, activation, length_mm, velocity_mm_s, xp=np):
    """Tendon force (N) of the rigid-tendon unit: ``l_T = l_0^T``, so ``l_M cos alpha = l_MT -
    l_0^T`` and ``v_M = v_MT cos alpha``.

    Parameters
    ----------
    activation : float or array
        ``a`` (dimensionless).
    length_mm, velocity_mm_s : float or array
        Musculotendon length ``l_MT`` (mm) and its rate ``v_MT`` (mm/s, positive lengthening).
    """
    fibre, cosine = fibre_geometry(parameters, length_mm - parameters.tendon_slack_length_mm, xp)
    length = fibre / parameters.optimal_fibre_length_mm
    velocity = velocity_mm_s * cosine / (parameters.max_contraction_velocity * parameters.optimal_fibre_length_mm)
    return parameters.max_isometric_force_n * (activation * active_force_length(length, xp) * force_velocity(velocity, xp)
                                               + passive_force_length(length, xp)) * cosine


def rigid_tendon_capacity(parameters: MusculotendonParameters, length_mm) -> np.ndarray:
    """``f_L(l~) cos alpha`` (dimensionless) of the rigid-tendon unit at ``l_MT`` (mm): the largest
    active isometric tendon force over ``F_max`` (the upper bound of ``--force-length``, seed eq. 5.13)."""
    fibre, cosine = fibre_geometry(parameters, np.asarray(length_mm, float) - parameters.tendon_slack_length_mm)
    return active_force_length(fibre / parameters.optimal_fibre_length_mm) * cosine


def _fibre_forces(parameters: MusculotendonParameters, fibre_mm, activation, velocity):
    """``(active, passive, cos alpha)`` of the compliant unit at fibre length ``l_M`` (mm)."""
    along = np.sqrt(np.maximum(fibre_mm**2 - parameters.thickness_mm**2, 0.0))
    length = fibre_mm / parameters.optimal_fibre_length_mm
    return activation * active_force_length(length) * force_velocity(velocity), passive_force_length(length), along / fibre_mm


def tendon_strain(parameters: MusculotendonParameters, length_mm, fibre_mm):
    """``eps = l_T / l_0^T - 1`` with ``l_T = l_MT - l_M cos alpha`` (mm in, dimensionless out)."""
    along = np.sqrt(np.maximum(np.asarray(fibre_mm, float) ** 2 - parameters.thickness_mm**2, 0.0))
    return (length_mm - along) / parameters.tendon_slack_length_mm - 1.0


def tendon_equilibrium_residual(parameters: MusculotendonParameters, activation, length_mm, fibre_mm, fibre_velocity_mm_s=0.0):
    """``f_T(eps) - (a f_L f_V + f_PE) cos alpha`` (normalised by ``F_max``): zero when the
    tendon and the pennated fibres carry the same force."""
    velocity = fibre_velocity_mm_s / (parameters.max_contraction_velocity * parameters.optimal_fibre_length_mm)
    active, passive, cosine = _fibre_forces(parameters, np.asarray(fibre_mm, float), activation, velocity)
    tendon = tendon_force_length(tendon_strain(parameters, length_mm, fibre_mm), parameters.tendon_strain_at_max)
    return tendon - (active + passive) * cosine


def equilibrium_fibre_length(parameters: MusculotendonParameters, activation: float, length_mm: float) -> float:
    """The isometric (``v_M = 0``) fibre length (mm) that zeroes
    :func:`tendon_equilibrium_residual` at ``l_MT`` (mm), by Brent's method between the
    thinnest fibre and the fibre of a slack tendon."""
    from scipy.optimize import brentq

    h = parameters.thickness_mm
    along_slack = length_mm - parameters.tendon_slack_length_mm
    longest = math.hypot(h, along_slack) if along_slack > 0 else None
    if longest is None:
        raise WorkbenchError(f"action line {parameters.name!r}: path {length_mm:.4g} mm is shorter than the tendon slack length")

    def residual(fibre):
        return float(tendon_equilibrium_residual(parameters, activation, length_mm, fibre))

    shortest = max(h, 1e-6 * parameters.optimal_fibre_length_mm) * (1 + 1e-9)
    if residual(longest) >= 0:  # nothing pulls on the fibres: the tendon stays slack
        return longest
    return brentq(residual, shortest, longest, xtol=1e-12, rtol=1e-14, maxiter=500)


def compliant_tendon_force(parameters: MusculotendonParameters, length_mm, fibre_mm) -> np.ndarray:
    """Tendon force (N) of the compliant unit: ``F_max f_T(eps)``."""
    strain = tendon_strain(parameters, length_mm, fibre_mm)
    return parameters.max_isometric_force_n * tendon_force_length(strain, parameters.tendon_strain_at_max)


def compliant_fibre_velocity(parameters: MusculotendonParameters, activation, length_mm, fibre_mm, *, floor: float = 1e-3):
    """``dl_M/dt`` (mm/s) of the compliant unit (the seed's eq. 3.27-3.28): the tendon force sets
    ``f_V = (f_T / cos alpha - f_PE) / (a f_L)``, inverted in closed form; ``a f_L`` is kept above
    ``floor`` and ``f_V`` within ``[0, 0.999 F_len]`` so the inverse exists."""
    fibre_mm = np.asarray(fibre_mm, float)
    along = np.sqrt(np.maximum(fibre_mm**2 - parameters.thickness_mm**2, 0.0))
    cosine = along / fibre_mm
    length = fibre_mm / parameters.optimal_fibre_length_mm
    tendon = tendon_force_length(tendon_strain(parameters, length_mm, fibre_mm), parameters.tendon_strain_at_max)
    drive = np.maximum(activation * active_force_length(length), floor)
    factor = np.clip((tendon / cosine - passive_force_length(length)) / drive, 0.0, 0.999 * LENGTHENING_ASYMPTOTE)
    return inverse_force_velocity(factor) * parameters.max_contraction_velocity * parameters.optimal_fibre_length_mm
