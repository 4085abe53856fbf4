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


def _outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij...,kl...->ijkl...", a, b)


def _delta_ik(b: np.ndarray) -> np.ndarray:
    """``δ_ik b_jl`` (``b`` a (3, 3, ...) field)."""
    return np.einsum("ik,jl...->ijkl...", IDENTITY, b)


def _delta_jl(b: np.ndarray) -> np.ndarray:
    """``b_ik δ_jl``."""
    return np.einsum("ik...,jl->ijkl...", b, IDENTITY)


def _broadcast_identity(shape: tuple) -> np.ndarray:
    return IDENTITY.reshape(3, 3, *([1] * (len(shape) - 2))) * np.ones(shape)


@dataclass
class Kinematics:
    """``F`` (3, 3, ...) and what every material needs of it; fibre ``N`` (3, ...) unit vectors
    in the reference configuration, or ``None``."""

    F: np.ndarray
    N: np.ndarray | None = None

    def __post_init__(self):
        F = self.F
        self.J = np.linalg.det(np.moveaxis(F, (0, 1), (-2, -1)))
        if np.any(self.J <= 0):
            raise FloatingPointError("an element is inverted (det F <= 0)")
        inverse = np.moveaxis(np.linalg.inv(np.moveaxis(F, (0, 1), (-2, -1))), (-2, -1), (0, 1))
        self.F_inv_T = np.swapaxes(inverse, 0, 1)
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

    def _dF_inv_T(self) -> np.ndarray:
        """``∂F⁻ᵀ_ij/∂F_kl = −F⁻ᵀ_il F⁻ᵀ_kj``."""
        return -np.einsum("il...,kj...->ijkl...", self.F_inv_T, self.F_inv_T)

    def _plain(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """``(I, ∂I/∂F, ∂²I/∂F∂F, α)`` of a plain invariant."""
        F = self.F
        if name == "I1":
            second = 2.0 * _delta_ik(_broadcast_identity(F.shape))
            return self.I1, 2.0 * F, second, -2.0 / 3.0
        if name == "I2":
            FC = np.einsum("ik...,kj...->ij...", F, self.C)
            first = 2.0 * (self.I1 * F - FC)
            # ∂(I1 F_ij)/∂F_kl = 2 F_kl F_ij + I1 δik δjl ; ∂(FC)_ij/∂F_kl = δik C_lj + F_il F_kj + B_ik δjl
            second = 2.0 * (2.0 * _outer(F, F) + self.I1 * _delta_ik(_broadcast_identity(F.shape))
                            - _delta_ik(np.swapaxes(self.C, 0, 1)) - np.einsum("il...,kj...->ijkl...", F, F)
                            - _delta_jl(self.B))
            return self.I2, first, second, -4.0 / 3.0
        if name == "I4":
            first = 2.0 * np.einsum("i...,j...->ij...", self.FN, self.N)
            NN = np.einsum("j...,l...->jl...", self.N, self.N)
            second = 2.0 * _delta_ik(NN)
            return self.I4, first, second, -2.0 / 3.0
        raise KeyError(name)

    def isochoric(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Ī, ∂Ī/∂F, ∂²Ī/∂F∂F)`` of ``name`` in ``"I1" | "I2" | "I4"``."""
        value, first, second, alpha = self._plain(name)
        scale = self.J ** alpha
        G = self.F_inv_T
        d_bar = scale * (first + alpha * value * G)
        dd_bar = scale * (second + alpha * (_outer(first, G) + _outer(G, first))
                          + alpha ** 2 * value * _outer(G, G) + alpha * value * self._dF_inv_T())
        return scale * value, d_bar, dd_bar

    def volumetric(self) -> tuple[np.ndarray, np.ndarray]:
        """``(∂J/∂F, ∂²J/∂F∂F) = (J F⁻ᵀ, J(F⁻ᵀ⊗F⁻ᵀ − F⁻ᵀ_il F⁻ᵀ_kj))``."""
        G = self.F_inv_T
        return self.J * G, self.J * (_outer(G, G) + self._dF_inv_T())

    def cauchy(self, P: np.ndarray) -> np.ndarray:
        """Cauchy stress ``σ = P Fᵀ / J`` from the first Piola-Kirchhoff stress (MPa)."""
        return np.einsum("ik...,jk...->ij...", P, self.F) / self.J

    def fibre_stretch(self) -> np.ndarray | None:
        """``λ_f = |F N|`` (1 where there are no fibres)."""
        return np.sqrt(self.I4) if self.N is not None else None
