"""Kernels of the manufactured solution of the mixed hyperelasticity
(plexem.physics.mechanics_mms): the load and the error functionals, in plexem.fem.loops'
conventions.  A template: ``stress_kernel`` is the mechanics stress kernel of the law
(stress_residual of plexem.physics.templates.stress_kernels, as MechanicsSolver holds it),
bound by plexem.fem.codegen.specialise.

Auxiliary layout: the mechanics' (xi, frame) and, for error_stress_cell, the 9 components of
Pi_h per cell after them; constants: the mechanics' followed by the amplitude s (the last).
"""

import numba
import numpy as np

from plexem.physics.hyperelasticity import WORK_SIZE, cofactor
from plexem.physics.incompressible import deformation_gradient, total_stress
from plexem.physics.mechanics_mms import exact_displacement, exact_gradient
from plexem.slots import stress_kernel


@numba.njit(cache=True, inline="always")
def _exact_stress(x, a, k, Pi, P, F):
    """Pi_exact = G(F) - p J I and P_exact = Pi F^-T at x; returns J_exact."""
    gu = np.empty((3, 3))
    p = exact_gradient(x, gu, k[k.shape[0] - 1])
    deformation_gradient(gu, F)
    stress_kernel(F, a, x, k, Pi, np.empty(WORK_SIZE))
    cof = np.empty((3, 3))
    J = cofactor(F, cof)  # cof F = J F^-T
    total_stress(Pi, p * J, Pi)
    for i in range(3):
        for j in range(3):
            P[i, j] = (Pi[i, 0] * cof[0, j] + Pi[i, 1] * cof[1, j] + Pi[i, 2] * cof[2, j]) / J
    return J


@numba.njit(cache=True)
def load_residual(u, gu, a, ga, x, k, f0, f1):
    """L[v] = int P_exact : grad v - int (J_exact - 1) q (the mass row is negated)."""
    Pi = np.empty((3, 3))
    P = np.empty((3, 3))
    F = np.empty((3, 3))
    J = _exact_stress(x, a, k, Pi, P, F)
    for c in range(f0.shape[0]):
        f0[c] = 0.0
        for d in range(3):
            f1[c, d] = P[c, d] if c < 3 else 0.0
    f0[3] = -(J - 1.0)


@numba.njit(cache=True)
def error_stress_cell(u, gu, a, ga, x, k):
    """|Pi_h - Pi_exact|^2 with Pi_h per cell in a[10:19]."""
    Pi = np.empty((3, 3))
    P = np.empty((3, 3))
    F = np.empty((3, 3))
    _exact_stress(x, a, k, Pi, P, F)
    s = 0.0
    for i in range(3):
        for j in range(3):
            d = a[10 + 3 * i + j] - Pi[i, j]
            s += d * d
    return s


@numba.njit(cache=True)
def error_stress_point(u, gu, a, ga, x, k):
    """|Pi_h - Pi_exact|^2 with Pi_h = G(F_h) - p_h J_h I at the point (two-field method)."""
    Pi = np.empty((3, 3))
    P = np.empty((3, 3))
    F = np.empty((3, 3))
    _exact_stress(x, a, k, Pi, P, F)
    Fh = np.empty((3, 3))
    deformation_gradient(gu, Fh)
    Pih = np.empty((3, 3))
    stress_kernel(Fh, a, x, k, Pih, np.empty(WORK_SIZE))
    Jh = cofactor(Fh, np.empty((3, 3)))
    total_stress(Pih, u[3] * Jh, Pih)
    s = 0.0
    for i in range(3):
        for j in range(3):
            d = Pih[i, j] - Pi[i, j]
            s += d * d
    return s


@numba.njit(cache=True)
def error_pressure(u, gu, a, ga, x, k):
    """(p_h - p_exact)^2."""
    gx = np.empty((3, 3))
    p = exact_gradient(x, gx, k[k.shape[0] - 1])
    return (u[3] - p) ** 2


@numba.njit(cache=True)
def error_displacement_h1(u, gu, a, ga, x, k):
    """|u_h - u|^2 + |grad u_h - grad u|^2."""
    ue = np.empty(3)
    exact_displacement(x, ue, k[k.shape[0] - 1])
    gx = np.empty((3, 3))
    exact_gradient(x, gx, k[k.shape[0] - 1])
    s = 0.0
    for i in range(3):
        s += (u[i] - ue[i]) ** 2
        for j in range(3):
            s += (gu[i, j] - gx[i, j]) ** 2
    return s
