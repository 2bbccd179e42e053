"""The thermo-electric two-variable Karma model (paper eqs. (2.5)-(2.6); docs/model.md,
"Electrophysiology").

    dv/dt = f(v, n) / tau_v(T) + I_ext        (plus diffusion, elsewhere)
    dn/dt = g(v, n) / tau_n(T)
    f(v, n) = -v + [v* - S(n)] [1 - tanh(v - v_star)] v^2 / 2,   S(n) = n^M
    g(v, n) = R(n) H(v - v_n) - [1 - H(v - v_n)] n,   H(x) = 1 for x > 0 else 0
    R(n) = (1 - (1 - e^-L) n) / (1 - e^-L)
    tau_v(T) = tau_v0 / (1 + beta (T - T0))      (linear "Moore" term)
    tau_n(T) = tau_n0 mu^(-(T - T0)/10)          (Q10 law)
Note the paper's two constants: v* = 1.5415 ("vs" here) multiplies the bracket, v_star = 3
is the tanh threshold.  Units: time ms, temperature degC, v and n dimensionless.
Constants arrays follow KARMA's order; the I_* integers index them.  The solvers see these
laws through the ionic model interface (plexem.physics.cell_model.KARMA_ACTIVATION).
"""

import math

import numba

from plexem.physics.parameters import ParameterSet

KARMA = ParameterSet("karma_", [
    ("vstar", 3.0, "-", "tanh threshold v_star of f"),
    ("vs", 1.5415, "-", "v^* in the bracket [v^* - n^M] of f"),
    ("vn", 1.0, "-", "recovery threshold v_n of g"),
    ("tau_v0", 2.5, "ms", "tau_v at T0"),
    ("tau_n0", 250.0, "ms", "tau_n at T0"),
    ("beta", 0.008, "1/degC", "Moore coefficient of tau_v(T)"),
    ("mu", 1.5, "-", "Q10 base of tau_n(T)"),
    ("L", 0.9, "-", "restitution parameter of R(n)"),
    ("M", 9.0, "-", "dispersion exponent of S(n) = n^M"),
    ("T0", 37.0, "degC", "reference temperature"),
])
I_VSTAR, I_VS, I_VN, I_TAU_V0, I_TAU_N0, I_BETA, I_MU, I_L, I_M, I_T0 = range(10)


@numba.njit(cache=True)
def heaviside(x):
    """H(x) = 1 for x > 0, 0 for x <= 0 (the paper's convention, H(0) = 0)."""
    return 1.0 if x > 0.0 else 0.0


@numba.njit(cache=True)
def reaction(v, n, k):
    """f(v, n) of the Karma model."""
    return -v + (k[I_VS] - n ** k[I_M]) * (1.0 - math.tanh(v - k[I_VSTAR])) * v * v / 2.0


@numba.njit(cache=True)
def restitution(n, k):
    """R(n) = (1 - (1 - e^-L) n) / (1 - e^-L)."""
    e = 1.0 - math.exp(-k[I_L])
    return (1.0 - e * n) / e


@numba.njit(cache=True)
def recovery(v, n, k):
    """g(v, n) = R(n) H(v - v_n) - [1 - H(v - v_n)] n."""
    h = heaviside(v - k[I_VN])
    return restitution(n, k) * h - (1.0 - h) * n


@numba.njit(cache=True)
def tau_v(temperature, k):
    """tau_v(T) = tau_v0 / (1 + beta (T - T0))."""
    return k[I_TAU_V0] / (1.0 + k[I_BETA] * (temperature - k[I_T0]))


@numba.njit(cache=True)
def tau_n(temperature, k):
    """tau_n(T) = tau_n0 mu^(-(T - T0)/10)."""
    return k[I_TAU_N0] * k[I_MU] ** (-(temperature - k[I_T0]) / 10.0)
