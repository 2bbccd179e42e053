"""Pointwise kernels of the standard operators, for any number of components.

These are discretisation tools (mass, Laplacian, measure), not physics: the Karma model or
the Holzapfel-Ogden law live in plexem.physics.
"""

import numba


@numba.njit(cache=True)
def zero_residual(u, gu, a, ga, x, k, f0, f1):
    for c in range(f0.shape[0]):
        f0[c] = 0.0
        for d in range(3):
            f1[c, d] = 0.0


@numba.njit(cache=True)
def mass_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """g0 = I: the consistent mass matrix of every component."""
    n = g0.shape[0]
    for c in range(n):
        for e in range(n):
            g0[c, e] = 1.0 if c == e else 0.0
            for d in range(3):
                g1[c, e, d] = 0.0
                g2[c, e, d] = 0.0
                for f in range(3):
                    g3[c, e, d, f] = 0.0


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
    n = g0.shape[0]
    for c in range(n):
        for e in range(n):
            g0[c, e] = 0.0
            for d in range(3):
                g1[c, e, d] = 0.0
                g2[c, e, d] = 0.0
                for f in range(3):
                    g3[c, e, d, f] = 1.0 if (c == e and d == f) else 0.0


@numba.njit(cache=True)
def unit(u, gu, a, ga, x, k):
    """1: integrates to the volume (cells) or the area (faces)."""
    return 1.0


@numba.njit(cache=True)
def unit_face(u, gu, a, ga, x, n, k):
    return 1.0


@numba.njit(cache=True)
def first_component(u, gu, a, ga, x, k):
    """u_0: integrates to the (M-weighted) total of the first component."""
    return u[0]


@numba.njit(cache=True)
def unit_source_first(u, gu, a, ga, x, k, f0, f1):
    """f0 = (1, 0, ...): assembles the lumped (row-sum) mass of the first component."""
    for c in range(f0.shape[0]):
        f0[c] = 1.0 if c == 0 else 0.0
        for d in range(3):
            f1[c, d] = 0.0


@numba.njit(cache=True)
def mass_first_jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3):
    """g0 = e0 e0^T: the consistent mass of the first component only."""
    n = g0.shape[0]
    for c in range(n):
        for e in range(n):
            g0[c, e] = 1.0 if (c == 0 and e == 0) else 0.0
            for d in range(3):
                g1[c, e, d] = 0.0
                g2[c, e, d] = 0.0
                for f in range(3):
                    g3[c, e, d, f] = 0.0
