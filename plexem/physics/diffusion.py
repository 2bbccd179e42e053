"""Nonlinear, anisotropic, strain-dependent diffusion (paper eq. (2.7); docs/model.md).

    D(v, F) = [D0/2 + D1 v + D2 v^2] J C^-1 + D0/2 J F^-1 (f (x) f) F^-T,   f = F f0
(pulled back to the reference configuration; C = F^T F, J = det F).  With f = F f0 the
second term equals D0/2 J f0 (x) f0; the normalised variant f = F f0 / |F f0| is
selectable.  Diffusivities here are in cm^2/ms (the paper's table is in cm^2/s: multiply by
1e-3).

The law is written once, in pieces, for every solver that integrates it:

    D(v, F) = D(0, F) + s(v) N(F),     dD/dv = s'(v) N(F),
    N(F)    = J C^-1 = J F^-1 F^-T                          (pulled_back_identity)
    D(0, F) = D0/2 N(F) + D0/2 J c f0 (x) f0                (rest_tensor; c: fibre_scale)
    s(v)    = D1 v + D2 v^2,   s'(v) = D1 + 2 D2 v          (self_diffusion, ..._slope)
F is passed as its 9 entries, row-major; symmetric tensors come back as 6-tuples
(xx, yy, zz, xy, xz, yz), which numba keeps in registers.

``diffusion_tensor`` (the generic pointwise kernels of plexem.physics.monodomain) composes
them.  The EP solver's fast path (plexem.solvers.ep) relies on this split: it assembles
K0 = K(D(0, F)) as a matrix from ``rest_tensor``, keeps N(F) from ``rest_tensor`` at every
Gauss point (for any F, per cell or per point), and evaluates only the scalar s(v) and
s'(v) in its residual and Jacobian loops.  Whoever changes the law must keep it of this
form: the v-dependence a scalar function s(v) with s(0) = 0 times a tensor N(F) that does
not depend on v, and D(0, F) free of v, both symmetric.  Changing s, N or D(0, F) here
changes both paths; a law not of this form needs a new fast path (tests/test_ep.py compares
the two).
"""

import numba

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
def pulled_back_identity(F):
    """(N, J): N(F) = J C^-1 = J F^-1 F^-T as a 6-tuple and J = det F, for F given as its
    9 entries, row-major.  With the cofactor matrix A (F^-1 = A^T / J), N = A A^T / J."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = (F[0], F[1], F[2], F[3], F[4], F[5],
                                                   F[6], F[7], F[8])
    a00 = f11 * f22 - f12 * f21  # rows of A: the cofactors of F's rows
    a01 = f12 * f20 - f10 * f22
    a02 = f10 * f21 - f11 * f20
    a10 = f02 * f21 - f01 * f22
    a11 = f00 * f22 - f02 * f20
    a12 = f01 * f20 - f00 * f21
    a20 = f01 * f12 - f02 * f11
    a21 = f02 * f10 - f00 * f12
    a22 = f00 * f11 - f01 * f10
    J = f00 * a00 + f01 * a01 + f02 * a02
    r = 1.0 / J
    # (F^-1 F^-T)_ij = (A^T A)_ij / J^2: columns of A
    return ((a00 * a00 + a10 * a10 + a20 * a20) * r, (a01 * a01 + a11 * a11 + a21 * a21) * r,
            (a02 * a02 + a12 * a12 + a22 * a22) * r, (a00 * a01 + a10 * a11 + a20 * a21) * r,
            (a00 * a02 + a10 * a12 + a20 * a22) * r,
            (a01 * a02 + a11 * a12 + a21 * a22) * r), J


@numba.njit(inline="always")
def fibre_scale(F, f0, k):
    """J F^-1 (f (x) f) F^-T = J c f0 (x) f0: c = 1 for f = F f0, c = 1 / |F f0|^2 for the
    normalised variant (F^-1 f is f0 or f0 / |F f0|).  F: 9 entries, row-major."""
    if k[I_NORMALISED] == 0.0:
        return 1.0
    s = 0.0
    for i in range(3):
        fi = F[3 * i] * f0[0] + F[3 * i + 1] * f0[1] + F[3 * i + 2] * f0[2]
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
def rest_tensor(F, f0, k):
    """(D, N, J): D = D(0, F) = D0/2 N(F) + D0/2 J c f0 (x) f0 (fibre_scale) and N = N(F),
    6-tuples, and J, for F (9 entries, row-major) and the unit reference fibre f0."""
    N, J = pulled_back_identity(F)
    half = k[I_D0] / 2.0
    b = half * J * fibre_scale(F, f0, k)
    x, y, z = f0[0], f0[1], f0[2]
    D = (half * N[0] + b * x * x, half * N[1] + b * y * y, half * N[2] + b * z * z,
         half * N[3] + b * x * y, half * N[4] + b * x * z, half * N[5] + b * y * z)
    return D, N, J


# The 6-tuple index of entry (i, j) of a symmetric tensor.
SYM = ((0, 3, 4), (3, 1, 5), (4, 5, 2))


@numba.njit(cache=True)
def diffusion_tensor(v, F, f0, k, D, dD):
    """D = D(v, F) and dD = dD/dv (3 x 3 arrays each) for F (3 x 3) and fibre direction f0
    (unit, reference): D(0, F) + s(v) N(F) and s'(v) N(F)."""
    D0, N, _ = rest_tensor(F.reshape(9), f0, k)
    s = self_diffusion(v, k)
    ds = self_diffusion_slope(v, k)
    for i in range(3):
        for j in range(3):
            m = SYM[i][j]
            D[i, j] = D0[m] + s * N[m]
            dD[i, j] = ds * N[m]
