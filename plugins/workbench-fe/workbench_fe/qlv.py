"""Tendons and ligaments as 1-D quasi-linear viscoelastic bars (Fung 1972; seed §5.4.2,
eq. 5.21-5.24).

``T(t) = ∫ G(t − τ) dT^e/dτ dτ`` with Trevisan's elastic response
``T^e(λ) = A (e^{B(λ−1)} − 1) − A B (λ − 1)`` and the Prony relaxation function
``G(t) = 1 − Σ g_α (1 − e^{−t/τ_α})``.  The convolution is integrated exactly for ``T^e`` piecewise
linear in time (the recursive update of Simo & Hughes, *Computational Inelasticity* §10.3, the one
ABAQUS and FEBio use), so a stretch history sampled finely enough gives the closed form.

Units: ``A`` and ``T`` in N (the bar's tension; MPa if per area), time in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench_fe.materials import Prony


@dataclass(frozen=True)
class TrevisanBar:
    """Elastic response ``T^e(λ) = A (e^{B(λ−1)} − 1) − A B (λ − 1)`` (zero in compression)."""

    A: float
    B: float

    def __post_init__(self):
        if not (self.A > 0 and self.B > 0):
            raise ValueError(f"Trevisan constants must be positive (A = {self.A}, B = {self.B})")

    def elastic_tension(self, stretch) -> np.ndarray:
        x = np.maximum(np.asarray(stretch, float) - 1.0, 0.0)
        return self.A * (np.expm1(self.B * x) - self.B * x)


def relaxation(prony: list[Prony], time_s) -> np.ndarray:
    """``G(t) = 1 − Σ g_α (1 − e^{−t/τ_α})`` (eq. 5.23)."""
    t = np.asarray(time_s, float)
    return 1.0 - sum(p.g * -np.expm1(-t / p.tau_s) for p in prony)


def qlv_tension(bar: TrevisanBar, prony: list[Prony], time_s, stretch) -> np.ndarray:
    """Tension history ``T(t_n)`` of a bar stretched by ``stretch`` at times ``time_s`` (s,
    increasing; the bar is at rest before the first sample)."""
    t = np.asarray(time_s, float)
    elastic = bar.elastic_tension(stretch)
    if np.any(np.diff(t) <= 0):
        raise ValueError("times must increase")
    g_inf = 1.0 - sum(p.g for p in prony)
    internal = np.zeros(len(prony))
    tension = np.empty_like(elastic)
    previous_t, previous_e = t[0], 0.0
    for n, (tn, en) in enumerate(zip(t, elastic)):
        dt = tn - previous_t
        for a, p in enumerate(prony):
            decay = np.exp(-dt / p.tau_s)
            ramp = 1.0 if dt == 0 else -np.expm1(-dt / p.tau_s) / (dt / p.tau_s)
            internal[a] = decay * internal[a] + p.g * ramp * (en - previous_e)
        tension[n] = g_inf * en + internal.sum()
        previous_t, previous_e = tn, en
    return tension
