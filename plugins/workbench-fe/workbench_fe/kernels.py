"""Compiled element loops of the tangent stiffness on linear tetrahedra.

The element matrices (12 x 12 per tetrahedron) of a few thousand elements are too small for
numpy's vectorisation to pay: forming the fourth-order tangent ``A[i, j, k, l]`` of every element
as (3, 3, 3, 3, elements) arrays and contracting it with the shape-function gradients costs most
of an assembly.  These loops do it element by element and sum straight into the data array of
the tangent's fixed sparsity pattern (``slots``: the pattern position of every element-matrix
entry, in (a, c, b, d, element) order, from :class:`workbench_fe.solver._Tetrahedra`).

:func:`sum_invariant_stiffness` builds ``A`` itself from the invariant derivatives (the same
formulas as :func:`workbench_fe.materials.isochoric_response` and
:meth:`workbench_fe.tensors.Kinematics.volumetric`, which stay the reference and the route for
viscous materials); :func:`sum_element_stiffness` takes any ``A``.
"""

from __future__ import annotations

import numba
import numpy as np

#: the exponent ``α`` of ``Ī = J^α I`` for I1, I2 and I4 (in that order)
ALPHA = np.array([-2.0 / 3.0, -4.0 / 3.0, -2.0 / 3.0])


@numba.njit(cache=True, inline="always")
def _scatter_element(A, G, e, volume, slots, data, count, half):
    """``data[slots] += V ∂_i N_a A[c, i, d, j] ∂_j N_b`` for element ``e`` (``A`` (3, 3, 3, 3);
    ``half`` a (4, 3, 3, 3) work array)."""
    for a in range(4):
        for c in range(3):
            for d in range(3):
                for j in range(3):
                    half[a, c, d, j] = G[a, 0, e] * A[c, 0, d, j] + G[a, 1, e] * A[c, 1, d, j] + G[a, 2, e] * A[c, 2, d, j]
    for a in range(4):
        for c in range(3):
            for b in range(4):
                for d in range(3):
                    value = half[a, c, d, 0] * G[b, 0, e] + half[a, c, d, 1] * G[b, 1, e] + half[a, c, d, 2] * G[b, 2, e]
                    data[slots[(((a * 3 + c) * 4 + b) * 3 + d) * count + e]] += volume * value


@numba.njit(cache=True)
def sum_element_stiffness(G, A, volumes, slots, data):
    """Add every element's ``V ∂_i N_a A[c, i, d, j] ∂_j N_b`` to ``data[slots]``.

    Parameters
    ----------
    G : (4, 3, elements) array
        Shape-function gradients.
    A : (3, 3, 3, 3, elements) array
        ``∂P_ci/∂F_dj`` of every element.
    volumes : (elements,) array
    slots : (4 * 3 * 4 * 3 * elements,) int array
    data : (pattern entries,) array, added to in place
    """
    count = G.shape[2]
    local = np.empty((3, 3, 3, 3))
    half = np.empty((4, 3, 3, 3))
    for e in range(count):
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    for m in range(3):
                        local[i, j, k, m] = A[i, j, k, m, e]
        _scatter_element(local, G, e, volumes[e], slots, data, count, half)


@numba.njit(cache=True)
def sum_invariant_stiffness(G, F, fibres, first, second, pressure, volumes, slots, data):
    """Add every element's tangent stiffness to ``data[slots]`` for an isochoric energy
    ``W̄ = Σ_k f_k(Ī_k)`` of ``Ī1, Ī2, Ī4`` plus the nodal-pressure term ``p̄ ∂²J/∂F∂F``.

    Holzapfel (2000, §6.4): with ``G = F⁻ᵀ``, ``c_k = f'_k J^{α_k}``, ``H = Σ c_k α_k ∂I_k/∂F``,
    ``A = Σ f''_k ∂Ī_k⊗∂Ī_k + Σ c_k ∂²I_k + H⊗G + G⊗H + (Σ c_k α_k² I_k) G⊗G
    − (Σ c_k α_k I_k) G_il G_kj + p̄ J (G⊗G − G_il G_kj)``.

    Parameters
    ----------
    G : (4, 3, elements) array
        Shape-function gradients.
    F : (3, 3, elements) array
        Deformation gradients.
    fibres : (3, elements) array
        Reference fibre directions (zeros where ``f_4`` vanishes).
    first, second : (3, elements) arrays
        ``f'_k`` and ``f''_k`` (derivatives with respect to ``Ī_k``) for k = I1, I2, I4.
    pressure : (elements,) array
        ``p̄`` at every element.
    volumes, slots, data
        As :func:`sum_element_stiffness`.
    """
    count = G.shape[2]
    A = np.empty((3, 3, 3, 3))
    half = np.empty((4, 3, 3, 3))
    f = np.empty((3, 3))
    g = np.empty((3, 3))
    C = np.empty((3, 3))
    B = np.empty((3, 3))
    FC = np.empty((3, 3))
    d1 = np.empty((3, 3))
    H = np.empty((3, 3))
    dbar = np.empty((3, 3))
    FN = np.empty(3)
    N = np.empty(3)
    for e in range(count):
        for i in range(3):
            N[i] = fibres[i, e]
            for j in range(3):
                f[i, j] = F[i, j, e]
        J = (f[0, 0] * (f[1, 1] * f[2, 2] - f[1, 2] * f[2, 1]) - f[0, 1] * (f[1, 0] * f[2, 2] - f[1, 2] * f[2, 0])
             + f[0, 2] * (f[1, 0] * f[2, 1] - f[1, 1] * f[2, 0]))
        # G = F⁻ᵀ = cofactor(F) / J
        g[0, 0] = (f[1, 1] * f[2, 2] - f[1, 2] * f[2, 1]) / J
        g[0, 1] = (f[1, 2] * f[2, 0] - f[1, 0] * f[2, 2]) / J
        g[0, 2] = (f[1, 0] * f[2, 1] - f[1, 1] * f[2, 0]) / J
        g[1, 0] = (f[0, 2] * f[2, 1] - f[0, 1] * f[2, 2]) / J
        g[1, 1] = (f[0, 0] * f[2, 2] - f[0, 2] * f[2, 0]) / J
        g[1, 2] = (f[0, 1] * f[2, 0] - f[0, 0] * f[2, 1]) / J
        g[2, 0] = (f[0, 1] * f[1, 2] - f[0, 2] * f[1, 1]) / J
        g[2, 1] = (f[0, 2] * f[1, 0] - f[0, 0] * f[1, 2]) / J
        g[2, 2] = (f[0, 0] * f[1, 1] - f[0, 1] * f[1, 0]) / J
        for i in range(3):
            for j in range(3):
                C[i, j] = f[0, i] * f[0, j] + f[1, i] * f[1, j] + f[2, i] * f[2, j]
                B[i, j] = f[i, 0] * f[j, 0] + f[i, 1] * f[j, 1] + f[i, 2] * f[j, 2]
        I1 = C[0, 0] + C[1, 1] + C[2, 2]
        trace_CC = 0.0
        for i in range(3):
            for j in range(3):
                trace_CC += C[i, j] * C[j, i]
                FC[i, j] = f[i, 0] * C[0, j] + f[i, 1] * C[1, j] + f[i, 2] * C[2, j]
        I2 = 0.5 * (I1 * I1 - trace_CC)
        for i in range(3):
            FN[i] = f[i, 0] * N[0] + f[i, 1] * N[1] + f[i, 2] * N[2]
        I4 = FN[0] * FN[0] + FN[1] * FN[1] + FN[2] * FN[2]
        A[:] = 0.0
        H[:] = 0.0
        gg = 0.0
        swapped = 0.0
        for k in range(3):
            df, ddf = first[k, e], second[k, e]
            if df == 0.0 and ddf == 0.0:
                continue
            alpha = ALPHA[k]
            scale = J ** alpha
            for i in range(3):
                for j in range(3):
                    if k == 0:
                        d1[i, j] = 2.0 * f[i, j]
                    elif k == 1:
                        d1[i, j] = 2.0 * (I1 * f[i, j] - FC[i, j])
                    else:
                        d1[i, j] = 2.0 * FN[i] * N[j]
            value = I1 if k == 0 else (I2 if k == 1 else I4)
            c = df * scale
            for i in range(3):
                for j in range(3):
                    dbar[i, j] = scale * (d1[i, j] + alpha * value * g[i, j])
                    H[i, j] += c * alpha * d1[i, j]
            gg += c * alpha * alpha * value
            swapped += c * alpha * value
            for i in range(3):
                for j in range(3):
                    for m in range(3):
                        for n in range(3):
                            A[i, j, m, n] += ddf * dbar[i, j] * dbar[m, n]
            # c ∂²I_k/∂F_ij∂F_mn, only its non-zero entries
            if k == 0:
                for i in range(3):
                    for j in range(3):
                        A[i, j, i, j] += 2.0 * c
            elif k == 1:
                for i in range(3):
                    for j in range(3):
                        for m in range(3):
                            for n in range(3):
                                A[i, j, m, n] += 2.0 * c * (2.0 * f[i, j] * f[m, n] - f[i, n] * f[m, j])
                        for n in range(3):
                            A[i, j, i, n] -= 2.0 * c * C[j, n]
                            A[i, n, j, n] -= 2.0 * c * B[i, j]
                        A[i, j, i, j] += 2.0 * c * I1
            else:
                for i in range(3):
                    for j in range(3):
                        for n in range(3):
                            A[i, j, i, n] += 2.0 * c * N[j] * N[n]
        pJ = pressure[e] * J
        for i in range(3):
            for j in range(3):
                for m in range(3):
                    for n in range(3):
                        A[i, j, m, n] += (H[i, j] * g[m, n] + g[i, j] * H[m, n] + (gg + pJ) * g[i, j] * g[m, n]
                                          - (swapped + pJ) * g[i, n] * g[m, j])
        _scatter_element(A, G, e, volumes[e], slots, data, count, half)
