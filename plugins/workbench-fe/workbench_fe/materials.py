"""Hyperelastic (and quasi-linear viscoelastic) materials of the soft tissues (seed §4.3–4.4,
§5.4.2, Appendix D), each a validated parameter set with its strain energy.

Every material is *decoupled*: ``W = W̄(Ī1, Ī2, Ī4) + U(J)`` with the isochoric invariants of
:mod:`workbench_fe.tensors` and ``U = κ/2 (J − 1)²`` (the seed's ``(J − 1)²/D`` with
``κ = 2/D``), the volumetric part being handled by the solver's nodal pressure.  ``W̄`` is a sum of
functions of one invariant each, so a material gives only those functions and their first two
derivatives.  Units: stresses and moduli MPa (N/mm²), stretches dimensionless.

========================  ===========================================================  ==========
``model``                 ``W̄``                                                         parameters
========================  ===========================================================  ==========
``neo_hookean``           ``μ/2 (Ī1 − 3)``                                              mu, bulk
``mooney_rivlin``         ``c10 (Ī1 − 3) + c01 (Ī2 − 3)``                               c10, c01, bulk
``veronda_westmann``      ``c1 (e^{β(Ī1−3)} − 1) + c2 (Ī2 − 3)`` (eq. 5.25)              c1, beta, c2, bulk
``humphrey_yin``          ``c (e^{b(Ī1−3)} − 1) + A (e^{a(λ̄f−1)²} − 1)`` (eq. 5.29)      c, b, A, a, bulk
                          ``+ T0 ∫ f_PE + T0 ∫ f_SE(λ̄f, ζ^CE)`` (eq. 5.30, D.2.2–D.2.4)  T0
========================  ===========================================================  ==========

``prony = [{g = 0.3, tau_s = 0.5}, …]`` on any material makes its isochoric stress quasi-linear
viscoelastic (eq. 5.32–5.35): ``G(t) = 1 − Σ g_α (1 − e^{−t/τ_α})``.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from workbench_fe.tensors import Kinematics

#: the seed's Zajac series element (D.2.3-D.2.4): f_SE = 0.1 (e^{100 (λ - 1 - ζ)} - 1)
SERIES_SCALE = 0.1
SERIES_EXPONENT = 100.0
#: the seed's parallel element (D.2.2, Chen & Zeltzer 1992): f_PE = 4 (λ - 1)^2 for λ > 1
PARALLEL_SCALE = 4.0


class Prony(BaseModel):
    """One Prony term ``g (1 − e^{−t/τ})`` of the relaxation function (eq. 5.23)."""

    model_config = ConfigDict(extra="forbid")
    g: float = Field(ge=0.0, lt=1.0, description="relative modulus")
    tau_s: float = Field(gt=0.0, description="relaxation time (s)")


class _Material(BaseModel):
    model_config = ConfigDict(extra="forbid")
    region: int | str | None = None
    bulk: float = Field(gt=0.0, description="bulk modulus κ (MPa)")
    prony: list[Prony] = Field(default_factory=list)

    @model_validator(mode="after")
    def _relaxation(self):
        if sum(term.g for term in self.prony) >= 1.0:
            raise ValueError("the Prony moduli g must sum to less than 1 (G(∞) = 1 − Σ g > 0)")
        return self

    needs_fibres: ClassVar[bool] = False

    def terms(self, kin: Kinematics, zeta: float):
        """``[(invariant, f, f', f'')]``: ``W̄ = Σ f(Ī)`` and its derivatives, per quadrature point."""
        raise NotImplementedError

    def initial_shear_modulus(self) -> float:
        """``μ0`` (MPa): ``2 (∂W/∂I1 + ∂W/∂I2)`` at ``F = I``."""
        raise NotImplementedError


def _linear(slope, value):
    return slope * (value - 3.0), np.full_like(value, slope), np.zeros_like(value)


class NeoHookean(_Material):
    model: Literal["neo_hookean"]
    mu: float = Field(gt=0.0, description="shear modulus (MPa)")

    def terms(self, kin, zeta):
        return [("I1", *_linear(self.mu / 2.0, kin.I1_bar))]

    def initial_shear_modulus(self):
        return self.mu


class MooneyRivlin(_Material):
    model: Literal["mooney_rivlin"]
    c10: float = Field(gt=0.0, description="MPa")
    c01: float = Field(ge=0.0, description="MPa")

    def terms(self, kin, zeta):
        return [("I1", *_linear(self.c10, kin.I1_bar)), ("I2", *_linear(self.c01, kin.I2_bar))]

    def initial_shear_modulus(self):
        return 2.0 * (self.c10 + self.c01)


def _exponential(scale, rate, value):
    """``scale (e^{rate (value − 3)} − 1)`` and its derivatives in ``value``."""
    e = np.exp(rate * (value - 3.0))
    return scale * (e - 1.0), scale * rate * e, scale * rate ** 2 * e


class VerondaWestmann(_Material):
    model: Literal["veronda_westmann"]
    c1: float = Field(gt=0.0, description="MPa")
    beta: float = Field(gt=0.0, description="dimensionless")
    c2: float = Field(description="MPa; may be negative (FEBio's form has c2 = −c1 β / 2)")

    @model_validator(mode="after")
    def _stable(self):
        if self.initial_shear_modulus() <= 0:
            raise ValueError(f"initial shear modulus 2 (c1 beta + c2) = {self.initial_shear_modulus():g} MPa "
                             "must be positive (c2 too negative)")
        return self

    def terms(self, kin, zeta):
        return [("I1", *_exponential(self.c1, self.beta, kin.I1_bar)), ("I2", *_linear(self.c2, kin.I2_bar))]

    def initial_shear_modulus(self):
        return 2.0 * (self.c1 * self.beta + self.c2)


class HumphreyYin(_Material):
    model: Literal["humphrey_yin"]
    c: float = Field(gt=0.0, description="matrix modulus (MPa)")
    b: float = Field(gt=0.0, description="matrix exponent")
    A: float = Field(ge=0.0, description="passive fibre modulus (MPa)")
    a: float = Field(gt=0.0, description="passive fibre exponent")
    T0: float = Field(0.0, ge=0.0, description="Zajac's maximum isometric stress T0^M (MPa); 0: passive only")
    needs_fibres: ClassVar[bool] = True

    def terms(self, kin, zeta):
        lam = np.sqrt(kin.I4_bar)
        g, dg, ddg = self.fibre_energy(lam, zeta)
        # f(Ī4) = g(√Ī4): f' = g'/(2λ), f'' = (g'' − g'/λ) / (4λ²)
        return [("I1", *_exponential(self.c, self.b, kin.I1_bar)),
                ("I4", g, dg / (2.0 * lam), (ddg - dg / lam) / (4.0 * lam ** 2))]

    def fibre_energy(self, lam: np.ndarray, zeta: float):
        """Fibre energy ``g(λ)`` per volume (MPa) with ``g'`` (the fibre's nominal stress) and ``g''``."""
        x = lam - 1.0
        e = np.exp(self.a * x ** 2)
        g = self.A * (e - 1.0)
        dg = self.A * 2.0 * self.a * x * e
        ddg = self.A * (2.0 * self.a + 4.0 * self.a ** 2 * x ** 2) * e
        if self.T0 > 0:
            stretched = np.maximum(x, 0.0)
            g = g + self.T0 * PARALLEL_SCALE * stretched ** 3 / 3.0
            dg = dg + self.T0 * PARALLEL_SCALE * stretched ** 2
            ddg = ddg + self.T0 * PARALLEL_SCALE * 2.0 * stretched
            s = np.maximum(x - zeta, 0.0)
            es = np.exp(SERIES_EXPONENT * s)
            g = g + self.T0 * SERIES_SCALE * ((es - 1.0) / SERIES_EXPONENT - s)
            dg = dg + self.T0 * SERIES_SCALE * (es - 1.0)
            # at the kink (a fibre at rest) the tension side's stiffness: the one-sided zero would
            # leave the resting muscle's first tangent without fibres and its Newton step metres long
            ddg = ddg + self.T0 * SERIES_SCALE * SERIES_EXPONENT * es * (x >= zeta)
        return g, dg, ddg

    def initial_shear_modulus(self):
        return 2.0 * self.c * self.b


MATERIALS = {cls.model_fields["model"].annotation.__args__[0]: cls
             for cls in (NeoHookean, MooneyRivlin, VerondaWestmann, HumphreyYin)}


def presets() -> dict:
    """The material presets shipped in ``data/materials.toml`` (name -> model, parameters, source)."""
    import tomllib
    from importlib import resources

    return tomllib.loads(resources.files("workbench_fe").joinpath("data/materials.toml").read_text(encoding="utf-8"))


def material_from(document: dict):
    """The material a case's ``[[materials]]`` table describes (raises ``ValueError`` naming
    the unknown model, preset or bad parameter).  ``preset = "NAME"`` starts from a preset of
    :func:`presets`; the table's own ``model`` and ``parameters`` override it."""
    document = dict(document)
    if "preset" in document:
        name = document.pop("preset")
        known = presets()
        if name not in known:
            raise ValueError(f"unknown material preset {name!r} (known: {', '.join(sorted(known))})")
        document.setdefault("model", known[name]["model"])
        document["parameters"] = {**known[name]["parameters"], **document.get("parameters", {})}
    model = document.get("model")
    if model not in MATERIALS:
        raise ValueError(f"unknown material model {model!r} (known: {', '.join(sorted(MATERIALS))})")
    parameters = dict(document.get("parameters", {}))
    extra = {k: v for k, v in document.items() if k not in ("model", "parameters")}
    return MATERIALS[model](model=model, **parameters, **extra)


def isochoric_response(material: _Material, kin: Kinematics, zeta=0.0, *, tangent: bool = True):
    """``(W̄, P̄, Ā)``: isochoric energy (MPa), first Piola-Kirchhoff stress (MPa) and its
    derivative ``∂P/∂F`` (MPa; ``None`` unless ``tangent``) at every point of ``kin``.

    With ``c_k = f'_k J^{α_k}`` the Hessian is assembled once for all invariants:
    ``Ā = Σ f''_k ∂Ī_k⊗∂Ī_k + Σ c_k ∂²I_k + H⊗G + G⊗H + (Σ c_k α_k² I_k) G⊗G − (Σ c_k α_k I_k) G_il G_kj``
    with ``G = F⁻ᵀ`` and ``H = Σ c_k α_k ∂I_k`` (see :mod:`workbench_fe.tensors`)."""
    from workbench_fe.tensors import outer, swap_jl

    energy = np.zeros_like(kin.J)
    stress = np.zeros_like(kin.F)
    hessian = np.zeros((3, 3, *kin.F.shape)) if tangent else None
    H = np.zeros_like(kin.F)
    gg_coefficient = np.zeros_like(kin.J)
    swapped_coefficient = np.zeros_like(kin.J)
    for name, f, df, ddf in material.terms(kin, zeta):
        value, first, _, d_bar, alpha = kin.first(name)
        energy = energy + f
        stress = stress + df * d_bar
        if not tangent:
            continue
        c = df * kin.J ** alpha
        hessian += ddf * outer(d_bar, d_bar) + c * kin.plain_second(name)
        H += c * alpha * first
        gg_coefficient += c * alpha ** 2 * value
        swapped_coefficient += c * alpha * value
    if tangent:
        G = kin.F_inv_T
        GG = outer(G, G)
        hessian += outer(H, G) + outer(G, H) + gg_coefficient * GG - swapped_coefficient * swap_jl(GG)
    return energy, stress, hessian
