"""Pointwise weak form of the monodomain diffusion (the stiff, implicit part of paper
eq. (3.3d)): the residual f1 = D(v, F) grad v against grad w, and its exact Jacobian.

Solution layout (plexem.fem.loops): components (v, n, xi); only v diffuses.
Aux layout at each point: a[0:3] = f0 (unit fibre, reference), a[3:12] = F (row-major).
Constants: plexem.physics.diffusion.DIFFUSION (in cm^2/ms), then k[SHIFT] = the TS shift
a (dF/dUdot) which multiplies the consistent mass of v in the Jacobian when the mass is
assembled (k[MASS] = 1) and not applied as a separate matrix.
The time derivative terms are added by the solver (M Udot), not here.
"""

import numba
import numpy as np

from plexem.physics.diffusion import DIFFUSION, diffusion_tensor
from plexem.physics.kernel_blocks import zero_jacobian_blocks, zero_residual_blocks

SHIFT = len(DIFFUSION.names)
MASS = SHIFT + 1


@numba.njit(cache=True)
def _fibre_and_F(a, f0, F):
    for i in range(3):
        f0[i] = a[i]
        for j in range(3):
            F[i, j] = a[3 + 3 * i + j]


@numba.njit(cache=True)
def residual(u, gu, a, ga, x, k, f0, f1):
    """f1[v] = D(v, F) grad v; nothing else (mass terms come from the solver)."""
    fib = np.empty(3)
    F = np.empty((3, 3))
    D = np.empty((3, 3))
    dD = np.empty((3, 3))
    _fibre_and_F(a, fib, F)
    diffusion_tensor(u[0], F, fib, k, D, dD)
    zero_residual_blocks(f0, f1)
    for d in range(3):
        f1[0, d] = D[d, 0] * gu[0, 0] + D[d, 1] * gu[0, 1] + D[d, 2] * gu[0, 2]


@numba.njit(cache=True)
def jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """g3[v, v] = D(v, F); g2[v, v] = dD/dv grad v; g0[v, v] = shift (consistent mass)."""
    fib = np.empty(3)
    F = np.empty((3, 3))
    D = np.empty((3, 3))
    dD = np.empty((3, 3))
    _fibre_and_F(a, fib, F)
    diffusion_tensor(u[0], F, fib, k, D, dD)
    zero_jacobian_blocks(g0, g1, g2, g3)
    g0[0, 0] = k[SHIFT] * k[MASS]
    for d in range(3):
        g2[0, 0, d] = dD[d, 0] * gu[0, 0] + dD[d, 1] * gu[0, 1] + dD[d, 2] * gu[0, 2]
        for f in range(3):
            g3[0, 0, d, f] = D[d, f]
