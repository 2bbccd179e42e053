"""Guccione's transversely isotropic law, as in the community cardiac mechanics benchmark
(Land et al. 2015):

    W = C/2 (e^Q - 1),  Q = bf E_ff^2 + bt (E_ss^2 + E_nn^2 + 2 E_sn^2) + 2 bfs (E_fs^2 + E_fn^2)

with E = (C_E - I)/2 in the frame (f0, s0, n0).
"""

import math

import numba

from plexem.physics.parameters import ParameterSet

NAME = "guccione"
PARAMETERS = ParameterSet("guccione_", [
    ("C", 2.0, "kPa", "stiffness"),
    ("bf", 8.0, "-", "fibre exponent"),
    ("bt", 2.0, "-", "transverse exponent"),
    ("bfs", 4.0, "-", "fibre-transverse shear exponent"),
])
I_C, I_BF, I_BT, I_BFS = range(4)


def validate(values):
    """Raise ValueError naming the option unless C > 0 and bf, bt, bfs >= 0."""
    if not values["C"] > 0.0:
        raise ValueError(f"-guccione_C: the stiffness must be positive, got {values['C']:g} kPa")
    for name in ("bf", "bt", "bfs"):
        if not values[name] >= 0.0:
            raise ValueError(f"-guccione_{name}: exponents must be non-negative, got "
                             f"{values[name]:g}")


@numba.njit(cache=True, inline="always")
def energy(c, prm, dpsi, d2psi):
    """Psi(c) of the module doc, filling dpsi = dPsi/dc and d2psi = d2Psi/dc2 (c: the frame
    components of C_E, plexem.physics.materials; prm: PARAMETERS' array)."""
    bf, bt, bfs = prm[I_BF], prm[I_BT], prm[I_BFS]
    # Green-Lagrange components: E_ii = (c_ii - 1)/2, E_ij = c_ij/2.
    eff, ess, enn = 0.5 * (c[0] - 1.0), 0.5 * (c[1] - 1.0), 0.5 * (c[2] - 1.0)
    efs, efn, esn = 0.5 * c[3], 0.5 * c[4], 0.5 * c[5]
    q = (bf * eff * eff + bt * (ess * ess + enn * enn + 2.0 * esn * esn)
         + 2.0 * bfs * (efs * efs + efn * efn))
    # dQ/dc and d2Q/dc2 (diagonal), with dE/dc = 1/2.
    dq0, dq1, dq2 = bf * eff, bt * ess, bt * enn
    dq3, dq4, dq5 = 2.0 * bfs * efs, 2.0 * bfs * efn, 2.0 * bt * esn
    h = 0.5 * prm[I_C] * math.exp(q)
    dq = (dq0, dq1, dq2, dq3, dq4, dq5)
    d2q = (0.5 * bf, 0.5 * bt, 0.5 * bt, bfs, bfs, bt)
    for i in range(6):
        dpsi[i] = h * dq[i]
        for j in range(6):
            d2psi[i, j] = h * dq[i] * dq[j]
        d2psi[i, i] += h * d2q[i]
    return 0.5 * prm[I_C] * (math.exp(q) - 1.0)
