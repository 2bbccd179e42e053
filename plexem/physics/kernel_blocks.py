"""Helpers for pointwise kernels of the PETSc-style signature (residual blocks f0, f1;
Jacobian blocks g0..g3): a kernel fills only its nonzero terms after zeroing the rest."""

import numba


@numba.njit(cache=True, inline="always")
def zero_residual_blocks(f0, f1):
    """f0[c] = 0, f1[c, d] = 0."""
    for c in range(f0.shape[0]):
        f0[c] = 0.0
        for d in range(3):
            f1[c, d] = 0.0


@numba.njit(cache=True, inline="always")
def zero_jacobian_blocks(g0, g1, g2, g3):
    """g0[c, e] = 0, g1[c, e, d] = g2[c, e, d] = 0, g3[c, e, d, f] = 0."""
    n = g0.shape[0]
    for c in range(n):
        for e in range(n):
            g0[c, e] = 0.0
            for d in range(3):
                g1[c, e, d] = 0.0
                g2[c, e, d] = 0.0
                for f in range(3):
                    g3[c, e, d, f] = 0.0
