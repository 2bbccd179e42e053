"""The paper's manufactured solution for the passive mixed hyperelasticity (section 4,
experiment 1; docs/model.md "The paper's experiments", item 1):

    p = x^4 - y^4 - z^4,   u = s (x^4 + 2/5 yz, y^4 + 2/5 xz, z^4/10 - 2/5 xyz),

on the ring with circumferential fibres and radial sheets about y; s = 1 is the paper's
solution (an amplitude s < 1 keeps the deformation moderate: at s = 1 the radial stretch at
the outer radius is 1 + 4 x^3 = 1.5, where the paper's Holzapfel-Ogden sheet term
exp(b_s (I4s - 1)^2) reaches 1e7).  u is not divergence-free,
so the mass equation gets the source J_exact - 1; the momentum equation the body load
-Div P_exact and, on the Neumann faces, the traction P_exact N.  Both enter through one load
vector, L[v] = int P_exact : grad v (integration by parts of -Div P_exact, whose boundary
term is exactly the traction on the Neumann faces and vanishes on the Dirichlet ones).

The load and error kernels are the template plexem.physics.templates.mms_kernels,
specialised (plexem.fem.codegen) with the mechanics stress kernel of the law.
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
    """u = u_exact at x for the amplitude s."""
    X, Y, Z = x[0], x[1], x[2]
    u[0] = s * (X ** 4 + 0.4 * Y * Z)
    u[1] = s * (Y ** 4 + 0.4 * X * Z)
    u[2] = s * (Z ** 4 / 10.0 - 0.4 * X * Y * Z)


def exact_displacement_numpy(x, s=1.0):
    """u_exact at the points x (n x 3) for the amplitude s."""
    X, Y, Z = x[:, 0], x[:, 1], x[:, 2]
    return s * np.stack([X ** 4 + 0.4 * Y * Z, Y ** 4 + 0.4 * X * Z,
                         Z ** 4 / 10 - 0.4 * X * Y * Z], axis=1)


def ring_frame(x):
    """(n x 9) fibres circumferential about y, sheets radial, n0 = f0 x s0."""
    r = np.hypot(x[:, 0], x[:, 2])
    s0 = np.stack([x[:, 0] / r, np.zeros_like(r), x[:, 2] / r], axis=1)
    f0 = np.stack([-x[:, 2] / r, np.zeros_like(r), x[:, 0] / r], axis=1)
    return np.hstack([f0, s0, np.cross(f0, s0)])

