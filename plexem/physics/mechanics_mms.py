"""The paper's manufactured solution for the passive mixed hyperelasticity (section 4,
experiment 1; MODEL.md experiment 1):

    p = x^4 - y^4 - z^4,   u = s (x^4 + 2/5 yz, y^4 + 2/5 xz, z^4/10 - 2/5 xyz),

on the ring with circumferential fibres and radial sheets about y; s = 1 is the paper's
solution (an amplitude s < 1 keeps the deformation moderate: at s = 1 the radial stretch at
the outer radius is 1 + 4 x^3 = 1.5, where the paper's Holzapfel-Ogden sheet term
exp(b_s (I4s - 1)^2) reaches 1e7).  u is not divergence-free,
so the mass equation gets the source J_exact - 1; the momentum equation the body load
-Div P_exact and, on the Neumann faces, the traction P_exact N.  Both enter through one load
vector, L[v] = int P_exact : grad v (integration by parts of -Div P_exact, whose boundary
term is exactly the traction on the Neumann faces and vanishes on the Dirichlet ones).

``KERNEL_TEMPLATE`` is specialised (plexem.fem.codegen) with the mechanics stress kernel of
the law (plexem.physics.hyperelasticity) as ``stress_kernel``; its kernels follow
plexem.fem.loops' conventions, with the auxiliary layout of the mechanics (xi, frame, and
for the cell-wise stress error the 9 components of Pi_h per cell after them) and the
constants of the mechanics followed by the amplitude s (the last constant).
"""

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def exact_gradient(x, gu, s):
    """grad u_exact at x (gu[i, j] = d u_i / d x_j) for the amplitude s; returns p_exact."""
    X, Y, Z = x[0], x[1], x[2]
    gu[0, 0] = s * 4.0 * X ** 3
    gu[0, 1] = s * 0.4 * Z
    gu[0, 2] = s * 0.4 * Y
    gu[1, 0] = s * 0.4 * Z
    gu[1, 1] = s * 4.0 * Y ** 3
    gu[1, 2] = s * 0.4 * X
    gu[2, 0] = -s * 0.4 * Y * Z
    gu[2, 1] = -s * 0.4 * X * Z
    gu[2, 2] = s * (0.4 * Z ** 3 - 0.4 * X * Y)
    return X ** 4 - Y ** 4 - Z ** 4


@numba.njit(cache=True, inline="always")
def exact_displacement(x, u, s):
    X, Y, Z = x[0], x[1], x[2]
    u[0] = s * (X ** 4 + 0.4 * Y * Z)
    u[1] = s * (Y ** 4 + 0.4 * X * Z)
    u[2] = s * (Z ** 4 / 10.0 - 0.4 * X * Y * Z)


def exact_displacement_numpy(x, s=1.0):
    X, Y, Z = x[:, 0], x[:, 1], x[:, 2]
    return s * np.stack([X ** 4 + 0.4 * Y * Z, Y ** 4 + 0.4 * X * Z,
                         Z ** 4 / 10 - 0.4 * X * Y * Z], axis=1)


def exact_pressure_numpy(x):
    return x[:, 0] ** 4 - x[:, 1] ** 4 - x[:, 2] ** 4


def ring_frame(x):
    """(n x 9) fibres circumferential about y, sheets radial, n0 = f0 x s0."""
    r = np.hypot(x[:, 0], x[:, 2])
    s0 = np.stack([x[:, 0] / r, np.zeros_like(r), x[:, 2] / r], axis=1)
    f0 = np.stack([-x[:, 2] / r, np.zeros_like(r), x[:, 0] / r], axis=1)
    return np.hstack([f0, s0, np.cross(f0, s0)])


KERNEL_TEMPLATE = r'''
import numba
import numpy as np
from plexem.physics.hyperelasticity import cofactor
from plexem.physics.mechanics_mms import exact_displacement, exact_gradient

WORK = 320


@numba.njit(cache=True, inline="always")
def _exact_stress(x, a, k, Pi, P, F):
    """Pi_exact = G(F) - p J I and P_exact = Pi F^-T at x; returns J_exact."""
    gu = np.empty((3, 3))
    p = exact_gradient(x, gu, k[k.shape[0] - 1])
    for i in range(3):
        for j in range(3):
            F[i, j] = gu[i, j] + (1.0 if i == j else 0.0)
    stress_kernel(F, a, x, k, Pi, np.empty(WORK))
    cof = np.empty((3, 3))
    J = cofactor(F, cof)  # cof F = J F^-T
    for i in range(3):
        Pi[i, i] -= p * J
    for i in range(3):
        for j in range(3):
            P[i, j] = (Pi[i, 0] * cof[0, j] + Pi[i, 1] * cof[1, j] + Pi[i, 2] * cof[2, j]) / J
    return J


@numba.njit(cache=True)
def load_residual(u, gu, a, ga, x, k, f0, f1):
    # L[v] = int P_exact : grad v - int (J_exact - 1) q  (the mass row is negated).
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
    # |Pi_h - Pi_exact|^2 with Pi_h per cell in a[10:19].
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
    # |Pi_h - Pi_exact|^2 with Pi_h = G(F_h) - p_h J_h I at the point (two-field method).
    Pi = np.empty((3, 3))
    P = np.empty((3, 3))
    F = np.empty((3, 3))
    _exact_stress(x, a, k, Pi, P, F)
    Fh = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Fh[i, j] = gu[i, j] + (1.0 if i == j else 0.0)
    Pih = np.empty((3, 3))
    stress_kernel(Fh, a, x, k, Pih, np.empty(WORK))
    Jh = cofactor(Fh, np.empty((3, 3)))
    s = 0.0
    for i in range(3):
        for j in range(3):
            d = Pih[i, j] - (u[3] * Jh if i == j else 0.0) - Pi[i, j]
            s += d * d
    return s


@numba.njit(cache=True)
def error_pressure(u, gu, a, ga, x, k):
    gx = np.empty((3, 3))
    p = exact_gradient(x, gx, k[k.shape[0] - 1])
    return (u[3] - p) ** 2


@numba.njit(cache=True)
def error_displacement_h1(u, gu, a, ga, x, k):
    # |u_h - u|^2 + |grad u_h - grad u|^2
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
'''
