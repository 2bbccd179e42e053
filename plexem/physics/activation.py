"""Cell shortening and orthotropic active strain (paper eqs. (2.8)-(2.10); docs/model.md,
"Active strain").

    dxi/dt = l(xi, n) / tau_xi(T),   l(xi, n) = K1 xi^2 / (1 + n) - K2 n
    tau_xi(T) = tau_xi0 mut^(-(T - T0)/10)
    gamma_f = g0 xi,  gamma_n = K0 g0 xi,  gamma_s = 1/((1 + g0 xi)(1 + K0 g0 xi)) - 1
so det F_A = (1 + gf)(1 + gs)(1 + gn) = 1.  xi < 0 during contraction (driven by -K2 n).
l and tau_xi are the xi part of the ionic model plexem.physics.cell_model.KARMA_ACTIVATION,
whose active_strain_state names xi as the state the mechanics' active strain comes from.
"""

import numba
import numpy as np

from plexem.physics.parameters import ParameterSet

ACTIVATION = ParameterSet("activation_", [
    ("K0", 5.0, "-", "ratio gamma_n / gamma_f"),
    ("K1", 3.5, "-", "quadratic feedback of xi in l(xi, n)"),
    ("K2", 0.035, "-", "drive of xi by n in l(xi, n)"),
    ("tau_xi0", 0.5, "ms", "tau_xi at T0"),
    ("mut", 3.9, "-", "Q10 base of tau_xi(T)"),
    ("gamma0", 0.9, "-", "activation intensity g0"),
    ("T0", 37.0, "degC", "reference temperature"),
])
I_K0, I_K1, I_K2, I_TAU_XI0, I_MUT, I_GAMMA0, I_T0 = range(7)


@numba.njit(cache=True)
def shortening_rate(xi, n, k):
    """l(xi, n) = K1 xi^2 / (1 + n) - K2 n."""
    return k[I_K1] * xi * xi / (1.0 + n) - k[I_K2] * n


@numba.njit(cache=True)
def tau_xi(temperature, k):
    """tau_xi(T) = tau_xi0 mut^(-(T - T0)/10)."""
    return k[I_TAU_XI0] * k[I_MUT] ** (-(temperature - k[I_T0]) / 10.0)


@numba.njit(cache=True)
def active_strains(xi, k, out):
    """out = (gamma_f, gamma_s, gamma_n) from xi (paper eq. (2.8))."""
    gf = k[I_GAMMA0] * xi
    gn = k[I_K0] * k[I_GAMMA0] * xi
    out[0] = gf
    out[1] = 1.0 / ((1.0 + gf) * (1.0 + gn)) - 1.0
    out[2] = gn


def active_strains_numpy(xi, k):
    """(gamma_f, gamma_s, gamma_n) arrays for an array of xi."""
    xi = np.asarray(xi, dtype=float)
    gf = k[I_GAMMA0] * xi
    gn = k[I_K0] * k[I_GAMMA0] * xi
    return gf, 1.0 / ((1.0 + gf) * (1.0 + gn)) - 1.0, gn
