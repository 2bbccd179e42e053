"""Poisson-type model problems used to verify the discretisation (not cardiac physics).

Field layout: one scalar Q1 unknown u.  Manufactured solution on any domain:
    u_ex = sin(2x) cos(3y) exp(z),   -laplace(u_ex) = 12 u_ex (since 4 + 9 - 1 = 12).
Linear problem:     -div(grad u) = f,             f = 12 u_ex.
Nonlinear problem:  -div((1 + u^2) grad u) = f,   f = 12 u_ex (1 + u_ex^2) - 2 u_ex |grad u_ex|^2.
Kernels follow plexem.fem.loops (f0 against v, f1 against grad v, g0..g3 for the Jacobian).
"""

import math

import numba
import numpy as np


@numba.njit(cache=True)
def exact(x):
    return math.sin(2 * x[0]) * math.cos(3 * x[1]) * math.exp(x[2])


@numba.njit(cache=True)
def exact_gradient(x, g):
    s, c, e = math.sin(2 * x[0]), math.cos(3 * x[1]), math.exp(x[2])
    g[0] = 2 * math.cos(2 * x[0]) * c * e
    g[1] = -3 * s * math.sin(3 * x[1]) * e
    g[2] = s * c * e


def exact_numpy(x):
    """u_ex at an (n x 3) array of points."""
    x = np.asarray(x)
    return np.sin(2 * x[:, 0]) * np.cos(3 * x[:, 1]) * np.exp(x[:, 2])


@numba.njit(cache=True)
def f_linear(u, gu, a, ga, x, k, f0, f1):
    """-div(grad u) = 12 u_ex: f0 = -f, f1 = grad u."""
    f0[0] = -12.0 * exact(x)
    for d in range(3):
        f1[0, d] = gu[0, d]


@numba.njit(cache=True)
def g_linear(u, gu, a, ga, x, k, g0, g1, g2, g3):
    g0[0, 0] = 0.0
    for d in range(3):
        g1[0, 0, d] = 0.0
        g2[0, 0, d] = 0.0
        for e in range(3):
            g3[0, 0, d, e] = 1.0 if d == e else 0.0


@numba.njit(cache=True)
def f_nonlinear(u, gu, a, ga, x, k, f0, f1):
    """-div((1 + u^2) grad u) = f(u_ex)."""
    ue = exact(x)
    g = np.empty(3)
    exact_gradient(x, g)
    f0[0] = -(12.0 * ue * (1 + ue * ue) - 2 * ue * (g[0] ** 2 + g[1] ** 2 + g[2] ** 2))
    coef = 1.0 + u[0] * u[0]
    for d in range(3):
        f1[0, d] = coef * gu[0, d]


@numba.njit(cache=True)
def g_nonlinear(u, gu, a, ga, x, k, g0, g1, g2, g3):
    g0[0, 0] = 0.0
    coef = 1.0 + u[0] * u[0]
    for d in range(3):
        g1[0, 0, d] = 0.0
        # d f1_d / d u = 2 u grad_d u  (test gradient x trial value)
        g2[0, 0, d] = 2.0 * u[0] * gu[0, d]
        for e in range(3):
            g3[0, 0, d, e] = coef if d == e else 0.0


@numba.njit(cache=True)
def error_l2(u, gu, a, ga, x, k):
    """(u - u_ex)^2, to integrate for the squared L2 error."""
    return (u[0] - exact(x)) ** 2


@numba.njit(cache=True)
def error_h1(u, gu, a, ga, x, k):
    """|grad (u - u_ex)|^2, to integrate for the squared H1 seminorm error."""
    g = np.empty(3)
    exact_gradient(x, g)
    return (gu[0, 0] - g[0]) ** 2 + (gu[0, 1] - g[1]) ** 2 + (gu[0, 2] - g[2]) ** 2
