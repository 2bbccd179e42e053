"""Nonlinear, anisotropic, strain-dependent diffusion (paper eq. (2.6); MODEL.md).

    D(v, F) = [D0/2 + D1 v + D2 v^2] J C^-1 + D0/2 J F^-1 (f (x) f) F^-T,   f = F f0
(pulled back to the reference configuration; C = F^T F, J = det F).  With f = F f0 the
second term equals D0/2 J f0 (x) f0; the normalised variant f = F f0 / |F f0| is
selectable.  dD/dv = (D1 + 2 D2 v) J C^-1 (the fibre term does not depend on v).
Diffusivities here are in cm^2/ms (the paper's table is in cm^2/s: multiply by 1e-3).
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


@numba.njit(cache=True)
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


@numba.njit(cache=True)
def diffusion_tensor(v, F, f0, k, D, dD):
    """D = D(v, F) and dD = dD/dv (3 x 3 each) for fibre direction f0 (unit, reference)."""
    Finv = np.empty((3, 3))
    J = pullback(F, Finv)
    # J C^-1 = J F^-1 F^-T
    iso = k[I_D0] / 2.0 + k[I_D1] * v + k[I_D2] * v * v
    diso = k[I_D1] + 2.0 * k[I_D2] * v
    # F^-1 f with f = F f0 is f0 itself; the normalised variant divides by |F f0|.
    scale = 1.0
    if k[I_NORMALISED] != 0.0:
        s = 0.0
        for i in range(3):
            fi = F[i, 0] * f0[0] + F[i, 1] * f0[1] + F[i, 2] * f0[2]
            s += fi * fi
        scale = 1.0 / s
    for i in range(3):
        for j in range(3):
            cinv = Finv[i, 0] * Finv[j, 0] + Finv[i, 1] * Finv[j, 1] + Finv[i, 2] * Finv[j, 2]
            D[i, j] = iso * J * cinv + k[I_D0] / 2.0 * J * scale * f0[i] * f0[j]
            dD[i, j] = diso * J * cinv
