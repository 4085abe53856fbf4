"""Derivatives of the deformation gradient's invariants, for hyperelastic materials written as
``W(Ī1, Ī2, Ī4)`` (isochoric invariants) -- the one place where the kinematics of every material
live, so that a material supplies only ``∂W/∂Ī`` and ``∂²W/∂Ī∂Ī``.

Written by hand because no maintained library gives the first and second derivatives of the
isochoric invariants with respect to ``F`` as vectorised arrays (scikit-fem's autodiff needs JAX,
and symbolic tools are far slower per quadrature point).  Every tensor is laid out as scikit-fem
lays out its fields: tensor indices first, then ``(elements, quadrature points)``; ``F`` is
``(3, 3, ...)``, a fourth-order tensor ``(3, 3, 3, 3, ...)`` with ``A[i, j, k, l] = ∂P_ij/∂F_kl``.

Formulas (Holzapfel, *Nonlinear Solid Mechanics*, 2000, §6.4): with ``Ī = J^α I``,

``∂Ī/∂F = J^α (∂I/∂F + α I F⁻ᵀ)``,

``∂²Ī/∂F∂F = J^α [∂²I + α(∂I⊗F⁻ᵀ + F⁻ᵀ⊗∂I) + α² I F⁻ᵀ⊗F⁻ᵀ − α I F⁻ᵀ_il F⁻ᵀ_kj]``,

``α = −2/3`` for ``I1 = tr C`` and ``I4 = N·CN``, ``−4/3`` for ``I2 = ½(I1² − tr C²)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IDENTITY = np.eye(3)


def outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a_ij b_kl`` (broadcast multiplication: several times faster than einsum here)."""
    return a[:, :, None, None] * b[None, None]


def _delta_ik(b: np.ndarray) -> np.ndarray:
    """``δ_ik b_jl`` (``b`` a (3, 3, ...) field)."""
    out = np.zeros((3, 3, 3, 3, *b.shape[2:]))
    for i in range(3):
        out[i, :, i, :] = b
    return out


def _b_delta_jl(b: np.ndarray) -> np.ndarray:
    """``b_ik δ_jl``."""
    out = np.zeros((3, 3, 3, 3, *b.shape[2:]))
    for j in range(3):
        out[:, j, :, j] = b
    return out


def swap_jl(a: np.ndarray) -> np.ndarray:
    """``T_ijkl -> T_ilkj``."""
    return a.swapaxes(1, 3)


@dataclass
class Kinematics:
    """``F`` (3, 3, ...) and what every material needs of it; fibre ``N`` (3, ...) unit vectors
    in the reference configuration, or ``None``."""

    F: np.ndarray
    N: np.ndarray | None = None

    def __post_init__(self):
        F = self.F
        # F⁻ᵀ = cof(F) / J written out: eight times faster than numpy.linalg's det and inv on
        # stacks of 3 x 3 matrices, which first move the matrix axes last
        cof = np.empty_like(F)
        cof[0, 0] = F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1]
        cof[0, 1] = F[1, 2] * F[2, 0] - F[1, 0] * F[2, 2]
        cof[0, 2] = F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]
        cof[1, 0] = F[0, 2] * F[2, 1] - F[0, 1] * F[2, 2]
        cof[1, 1] = F[0, 0] * F[2, 2] - F[0, 2] * F[2, 0]
        cof[1, 2] = F[0, 1] * F[2, 0] - F[0, 0] * F[2, 1]
        cof[2, 0] = F[0, 1] * F[1, 2] - F[0, 2] * F[1, 1]
        cof[2, 1] = F[0, 2] * F[1, 0] - F[0, 0] * F[1, 2]
        cof[2, 2] = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
        self.J = F[0, 0] * cof[0, 0] + F[0, 1] * cof[0, 1] + F[0, 2] * cof[0, 2]
        if np.any(self.J <= 0):
            raise FloatingPointError("an element is inverted (det F <= 0)")
        self.F_inv_T = cof / self.J
        self.C = np.einsum("ki...,kj...->ij...", F, F)
        self.B = np.einsum("ik...,jk...->ij...", F, F)
        self.I1 = np.einsum("ii...->...", self.C)
        self.I2 = 0.5 * (self.I1 ** 2 - np.einsum("ij...,ji...->...", self.C, self.C))
        if self.N is not None:
            self.FN = np.einsum("ij...,j...->i...", F, self.N)
            self.I4 = np.einsum("i...,i...->...", self.FN, self.FN)
            self.I4_bar = self.J ** (-2.0 / 3.0) * self.I4
        self.I1_bar = self.J ** (-2.0 / 3.0) * self.I1
        self.I2_bar = self.J ** (-4.0 / 3.0) * self.I2

    def first(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """``(I, ∂I/∂F, Ī, ∂Ī/∂F, α)`` of ``name`` in ``"I1" | "I2" | "I4"``."""
        F = self.F
        if name == "I1":
            value, first, alpha = self.I1, 2.0 * F, -2.0 / 3.0
        elif name == "I2":
            value, alpha = self.I2, -4.0 / 3.0
            first = 2.0 * (self.I1 * F - np.einsum("ik...,kj...->ij...", F, self.C))
        elif name == "I4":
            value, alpha = self.I4, -2.0 / 3.0
            first = 2.0 * self.FN[:, None] * self.N[None, :]
        else:
            raise KeyError(name)
        scale = self.J ** alpha
        return value, first, scale * value, scale * (first + alpha * value * self.F_inv_T), alpha

    def plain_second(self, name: str) -> np.ndarray:
        """``∂²I/∂F∂F`` of a plain invariant."""
        F = self.F
        if name == "I1":
            return 2.0 * _delta_ik(np.broadcast_to(IDENTITY.reshape(3, 3, *([1] * (F.ndim - 2))), F.shape))
        if name == "I4":
            return 2.0 * _delta_ik(self.N[:, None] * self.N[None, :])
        if name == "I2":
            # ∂(I1 F_ij)/∂F_kl = 2 F_kl F_ij + I1 δik δjl ; ∂(FC)_ij/∂F_kl = δik C_lj + F_il F_kj + B_ik δjl
            identity = np.broadcast_to(IDENTITY.reshape(3, 3, *([1] * (F.ndim - 2))), F.shape)
            FF = outer(F, F)
            return 2.0 * (2.0 * FF + _delta_ik(self.I1 * identity - self.C) - swap_jl(FF)
                          - _b_delta_jl(self.B))
        raise KeyError(name)

    def volumetric(self) -> tuple[np.ndarray, np.ndarray]:
        """``(∂J/∂F, ∂²J/∂F∂F) = (J F⁻ᵀ, J(F⁻ᵀ⊗F⁻ᵀ − F⁻ᵀ_il F⁻ᵀ_kj))``."""
        G = self.F_inv_T
        GG = outer(G, G)
        return self.J * G, self.J * (GG - swap_jl(GG))

    def cauchy(self, P: np.ndarray) -> np.ndarray:
        """Cauchy stress ``σ = P Fᵀ / J`` from the first Piola-Kirchhoff stress (MPa)."""
        return np.einsum("ik...,jk...->ij...", P, self.F) / self.J

    def fibre_stretch(self) -> np.ndarray | None:
        """``λ_f = |F N|`` (1 where there are no fibres)."""
        return np.sqrt(self.I4) if self.N is not None else None
