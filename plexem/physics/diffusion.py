"""Nonlinear, anisotropic, strain-dependent diffusion (paper eq. (2.6); docs/model.md).

    D(v, F) = [D0/2 + D1 v + D2 v^2] J C^-1 + D0/2 J F^-1 (f (x) f) F^-T,   f = F f0
(pulled back to the reference configuration; C = F^T F, J = det F).  With f = F f0 the
second term equals D0/2 J f0 (x) f0; the normalised variant f = F f0 / |F f0| is
selectable.  Diffusivities here are in cm^2/ms (the paper's table is in cm^2/s: multiply by
1e-3).

The law is written once, in pieces, for every solver that integrates it:

    D(v, F) = D(0, F) + s(v) N(F),     dD/dv = s'(v) N(F),
    D(0, F) = D0/2 N(F) + D0/2 J F^-1 (f (x) f) F^-T       (rest_tensor)
    N(F)    = J C^-1 = J F^-1 F^-T                          (pulled_back_identity)
    s(v)    = D1 v + D2 v^2,   s'(v) = D1 + 2 D2 v          (self_diffusion, ..._slope)

``diffusion_tensor`` (the generic pointwise kernels of plexem.physics.monodomain) composes
them.  The EP solver's fast path (plexem.solvers.ep) relies on this split: it assembles
K0 = K(D(0, F)) as a matrix from ``rest_tensor``, precomputes ``pulled_back_identity`` at
every Gauss point (for any F, per cell or per point), and evaluates only the scalar s(v)
and s'(v) in its residual and Jacobian loops.  Whoever changes the law must keep it of
this form: the v-dependence a scalar function s(v) with s(0) = 0 times a tensor N(F) that
does not depend on v, and D(0, F) free of v.  Changing s, N or D(0, F) here changes both
paths; a law not of this form needs a new fast path (tests/test_ep.py compares the two).
"""

import numba
import numpy as np

from plexem.physics.parameters import ParameterSet

DIFFUSION = ParameterSet("diffusion_", [
    ("d0", 0.85, "cm^2/s", "D0: isotropic part D0/2 plus fibre part D0/2"),
    ("d1", 0.09, "cm^2/s", "D1: linear self-diffusion"),
    ("d2", 0.01, "cm^2/s", "D2: quadratic self-diffusion"),
    ("normalised", 0.0, "-", "1: use f = F f0 / |F f0| in the fibre term"),
])
I_D0, I_D1, I_D2, I_NORMALISED = range(4)
# Option values are cm^2/s (the paper's table); kernels work in cm^2/ms.
PER_SECOND_TO_PER_MS = 1e-3


def constants(values):
    """Kernel constants (cm^2/ms) from option values {name: value} in cm^2/s."""
    k = DIFFUSION.array(values)
    k[[I_D0, I_D1, I_D2]] *= PER_SECOND_TO_PER_MS
    return k


def is_nonlinear(k):
    """True if s(v) is not identically zero (D depends on v)."""
    return bool(k[I_D1] != 0.0 or k[I_D2] != 0.0)


@numba.njit(inline="always")
def pullback(F, Finv):
    """Finv = F^-1; returns J = det F."""
    a = F
    d = (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
         - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
         + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))
    r = 1.0 / d
    Finv[0, 0] = (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]) * r
    Finv[0, 1] = (a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]) * r
    Finv[0, 2] = (a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]) * r
    Finv[1, 0] = (a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]) * r
    Finv[1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * r
    Finv[1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * r
    Finv[2, 0] = (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]) * r
    Finv[2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * r
    Finv[2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * r
    return d


@numba.njit(inline="always")
def pulled_back_identity(F, Finv, N):
    """N = N(F) = J C^-1 = J F^-1 F^-T (3 x 3), the tensor that s(v) multiplies; Finv is
    scratch (F^-1 on return).  Returns J."""
    J = pullback(F, Finv)
    for i in range(3):
        for j in range(3):
            N[i, j] = J * (Finv[i, 0] * Finv[j, 0] + Finv[i, 1] * Finv[j, 1]
                           + Finv[i, 2] * Finv[j, 2])
    return J


@numba.njit(inline="always")
def fibre_scale(F, f0, k):
    """J F^-1 (f (x) f) F^-T = J c f0 (x) f0: c = 1 for f = F f0, c = 1 / |F f0|^2 for the
    normalised variant (F^-1 f is f0 or f0 / |F f0|)."""
    if k[I_NORMALISED] == 0.0:
        return 1.0
    s = 0.0
    for i in range(3):
        fi = F[i, 0] * f0[0] + F[i, 1] * f0[1] + F[i, 2] * f0[2]
        s += fi * fi
    return 1.0 / s


@numba.njit(inline="always")
def self_diffusion(v, k):
    """s(v) = D1 v + D2 v^2, the v-dependent factor of N(F) (s(0) = 0)."""
    return (k[I_D1] + k[I_D2] * v) * v


@numba.njit(inline="always")
def self_diffusion_slope(v, k):
    """s'(v) = D1 + 2 D2 v."""
    return k[I_D1] + 2.0 * k[I_D2] * v


@numba.njit(inline="always")
def rest_tensor(F, f0, k, Finv, N, D):
    """D = D(0, F) = D0/2 N(F) + D0/2 J c f0 (x) f0 (fibre_scale); also fills N = N(F)
    (Finv is scratch).  Returns J."""
    J = pulled_back_identity(F, Finv, N)
    half = k[I_D0] / 2.0
    fib = half * J * fibre_scale(F, f0, k)
    for i in range(3):
        for j in range(3):
            D[i, j] = half * N[i, j] + fib * f0[i] * f0[j]
    return J


@numba.njit(cache=True)
def diffusion_tensor(v, F, f0, k, D, dD):
    """D = D(v, F) and dD = dD/dv (3 x 3 each) for fibre direction f0 (unit, reference):
    D(0, F) + s(v) N(F) and s'(v) N(F)."""
    Finv = np.empty((3, 3))
    N = np.empty((3, 3))
    rest_tensor(F, f0, k, Finv, N, D)
    s = self_diffusion(v, k)
    ds = self_diffusion_slope(v, k)
    for i in range(3):
        for j in range(3):
            D[i, j] += s * N[i, j]
            dD[i, j] = ds * N[i, j]
