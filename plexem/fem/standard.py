"""Pointwise kernels of the standard operators, for any number of components.

These are discretisation tools (mass, Laplacian, measure), not physics: the Karma model or
the Holzapfel-Ogden law live in plexem.physics.
"""

import numba

from plexem.physics.kernel_blocks import zero_jacobian_blocks, zero_residual_blocks


@numba.njit(cache=True)
def laplace_residual(u, gu, a, ga, x, k, f0, f1):
    """f1 = grad u: the residual of -div(grad u) = 0 for every component."""
    for c in range(f0.shape[0]):
        f0[c] = 0.0
        for d in range(3):
            f1[c, d] = gu[c, d]


@numba.njit(cache=True)
def laplace_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """g3 = I (x) I: the stiffness matrix of the (vector) Laplacian."""
    zero_jacobian_blocks(g0, g1, g2, g3)
    for c in range(g0.shape[0]):
        for d in range(3):
            g3[c, c, d, d] = 1.0


@numba.njit(cache=True)
def unit(u, gu, a, ga, x, k):
    """1: integrates to the volume (cells) or the area (faces)."""
    return 1.0


@numba.njit(cache=True)
def unit_source_first(u, gu, a, ga, x, k, f0, f1):
    """f0 = (1, 0, ...): assembles the lumped (row-sum) mass of the first component."""
    zero_residual_blocks(f0, f1)
    f0[0] = 1.0


@numba.njit(cache=True)
def mass_first_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """g0 = e0 e0^T: the consistent mass of the first component only."""
    zero_jacobian_blocks(g0, g1, g2, g3)
    g0[0, 0] = 1.0
