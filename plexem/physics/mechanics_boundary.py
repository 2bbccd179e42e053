"""Boundary loads of the mechanics, pointwise (docs/model.md "Mechanics", boundary
conditions; paper eq. (3.3b)).  Kernels of plexem.fem's boundary loops for the
condensed mechanics space (components 0..2 displacement, 3 pressure), on reference faces
with outward unit normal N:

- follower pressure  P N = -p_N J F^-T N:   + int p_N cof(F) N . v dA.
  Sign decision (docs/model.md "Mechanics"): p_N > 0 pushes the surface along -N, so a
  positive cavity pressure on the endocardium inflates the cavity (the paper writes +p_N).
- Robin springs      P N = -eta J F^-T u:   + int eta cof(F) u . v dA, with eta constant or
  linear in one coordinate, eta(x) = eta_a + (eta_b - eta_a) (x_axis - x_a)/(x_b - x_a)
  (docs/model.md's eta(y) for the ventricle has eta_a = eta_max at y_a, eta_b = eta_min at y_b).
- dead traction      P N = t:               - int t . v dA (t in the constants, reference).

cof(F) = J F^-T, whose derivative is d cof_iA / dF_kL = (cof_iA cof_kL - cof_kA cof_iL) / J.
"""

import numba
import numpy as np

from plexem.physics.hyperelasticity import cofactor
from plexem.physics.incompressible import deformation_gradient
from plexem.physics.kernel_blocks import zero_jacobian_blocks, zero_residual_blocks

# Constants of the kernels.
P_PRESSURE = 0
R_ETA_A, R_ETA_B, R_AXIS, R_XA, R_XB = range(5)
T_TRACTION = 0


@numba.njit(cache=True, inline="always")
def _cofactor(gu, cof):
    """cof = cof(F) for F = I + gu[0:3]; returns J."""
    F = np.empty((3, 3))
    deformation_gradient(gu, F)
    return cofactor(F, cof)


@numba.njit(cache=True, inline="always")
def _cofactor_derivative_times(cof, J, w, g1, scale):
    """g1[i, k, L] += scale * sum_A d cof_iA / dF_kL w_A."""
    cw = (cof[0, 0] * w[0] + cof[0, 1] * w[1] + cof[0, 2] * w[2],
          cof[1, 0] * w[0] + cof[1, 1] * w[1] + cof[1, 2] * w[2],
          cof[2, 0] * w[0] + cof[2, 1] * w[1] + cof[2, 2] * w[2])
    for i in range(3):
        for kc in range(3):
            for L in range(3):
                g1[i, kc, L] += scale * (cw[i] * cof[kc, L] - cw[kc] * cof[i, L]) / J


@numba.njit(cache=True)
def follower_pressure_residual(u, gu, a, ga, x, n, k, f0, f1):
    """f0[i] = p_N (cof(F) N)_i, p_N = k[P_PRESSURE]: the follower pressure's load."""
    cof = gu[0:3, 0:3].copy()
    _cofactor(gu, cof)
    zero_residual_blocks(f0, f1)
    pn = k[P_PRESSURE]
    for i in range(3):
        f0[i] = pn * (cof[i, 0] * n[0] + cof[i, 1] * n[1] + cof[i, 2] * n[2])


@numba.njit(cache=True)
def follower_pressure_jacobian(u, gu, a, ga, x, n, k, g0, g1, g2, g3):
    """g1[i, k, L] = p_N d(cof(F) N)_i / dF_kL: the derivative of
    follower_pressure_residual."""
    cof = gu[0:3, 0:3].copy()
    J = _cofactor(gu, cof)
    zero_jacobian_blocks(g0, g1, g2, g3)
    _cofactor_derivative_times(cof, J, n, g1, k[P_PRESSURE])


@numba.njit(cache=True, inline="always")
def robin_eta(x, k):
    """eta at x: k[R_ETA_A] if k[R_AXIS] < 0, else linear in x[axis] from eta_a at x_a to
    eta_b at x_b."""
    axis = int(k[R_AXIS])
    if axis < 0:
        return k[R_ETA_A]
    s = (x[axis] - k[R_XA]) / (k[R_XB] - k[R_XA])
    return k[R_ETA_A] + (k[R_ETA_B] - k[R_ETA_A]) * s


@numba.njit(cache=True)
def robin_residual(u, gu, a, ga, x, n, k, f0, f1):
    """f0[i] = eta (cof(F) u)_i: the springs' load."""
    cof = gu[0:3, 0:3].copy()
    _cofactor(gu, cof)
    zero_residual_blocks(f0, f1)
    eta = robin_eta(x, k)
    for i in range(3):
        f0[i] = eta * (cof[i, 0] * u[0] + cof[i, 1] * u[1] + cof[i, 2] * u[2])


@numba.njit(cache=True)
def robin_jacobian(u, gu, a, ga, x, n, k, g0, g1, g2, g3):
    """g0 = eta cof(F) and g1[i, k, L] = eta d(cof(F) u)_i / dF_kL: the derivative of
    robin_residual."""
    cof = gu[0:3, 0:3].copy()
    J = _cofactor(gu, cof)
    zero_jacobian_blocks(g0, g1, g2, g3)
    eta = robin_eta(x, k)
    for i in range(3):
        for kc in range(3):
            g0[i, kc] = eta * cof[i, kc]
    _cofactor_derivative_times(cof, J, u, g1, eta)


@numba.njit(cache=True)
def traction_residual(u, gu, a, ga, x, n, k, f0, f1):
    """f0[i] = -t_i, t = k[T_TRACTION:T_TRACTION + 3] (a dead load: no Jacobian)."""
    zero_residual_blocks(f0, f1)
    for i in range(3):
        f0[i] = -k[T_TRACTION + i]
