"""Holzapfel-Ogden orthotropic exponential law (paper eq. (2.2); docs/model.md "Passive law").

    Psi = a/(2b) exp(b (I1E - 3)) + afs/(2 bfs) [exp(bfs I8fsE^2) - 1]
          + sum_{i=f,s} ai/(2 bi) [exp(bi ((I4iE - 1)_+)^2) - 1]

with the elastic invariants I1E = C_E:ff + C_E:ss + C_E:nn, I4fE = C_E:ff, I4sE = C_E:ss,
I8fsE = C_E:fs.  The (.)_+ switch keeps fibres and sheets from resisting compression.
"""

import math

import numba

from plexem.physics.parameters import ParameterSet

NAME = "holzapfel_ogden"
PARAMETERS = ParameterSet("ho_", [
    ("a", 0.333, "kPa", "isotropic stiffness"),
    ("b", 9.242, "-", "isotropic exponent"),
    ("af", 18.535, "kPa", "fibre stiffness"),
    ("bf", 15.972, "-", "fibre exponent"),
    ("as", 2.564, "kPa", "sheet stiffness"),
    ("bs", 10.446, "-", "sheet exponent"),
    ("afs", 0.417, "kPa", "fibre-sheet shear stiffness"),
    ("bfs", 11.602, "-", "fibre-sheet shear exponent"),
])
I_A, I_B, I_AF, I_BF, I_AS, I_BS, I_AFS, I_BFS = range(8)


def validate(values):
    """Raise ValueError naming the option unless every exponent is positive and every
    stiffness non-negative."""
    for name in PARAMETERS.names:
        v = values[name]
        if name.startswith("b"):
            if not v > 0.0:
                raise ValueError(f"-ho_{name}: exponents must be positive, got {v:g}")
        elif not v >= 0.0:
            raise ValueError(f"-ho_{name}: stiffnesses must be non-negative, got {v:g} kPa")


@numba.njit(cache=True, inline="always")
def _switched_exponential(e, a, b):
    """(value, first, second derivative in e) of the fibre/sheet term
    a/(2b) [exp(b (e)_+^2) - 1]: all zero in compression (e <= 0)."""
    if e <= 0.0:
        return 0.0, 0.0, 0.0
    x = math.exp(b * e * e)
    return a / (2.0 * b) * (x - 1.0), a * e * x, a * x * (1.0 + 2.0 * b * e * e)


@numba.njit(cache=True, inline="always")
def energy(c, prm, dpsi, d2psi):
    """Psi(c) of the module doc, filling dpsi = dPsi/dc and d2psi = d2Psi/dc2 (c: the frame
    components of C_E, plexem.physics.materials; prm: PARAMETERS' array)."""
    a, b = prm[I_A], prm[I_B]
    for i in range(6):
        dpsi[i] = 0.0
        for j in range(6):
            d2psi[i, j] = 0.0
    i1 = c[0] + c[1] + c[2]
    xi = math.exp(b * (i1 - 3.0))
    psi = a / (2.0 * b) * xi
    # Isotropic part: d/dc_k of I1E is 1 for ff, ss, nn.
    for i in range(3):
        dpsi[i] = 0.5 * a * xi
        for j in range(3):
            d2psi[i, j] = 0.5 * a * b * xi
    for i, ai, bi in ((0, prm[I_AF], prm[I_BF]), (1, prm[I_AS], prm[I_BS])):
        w, w1, w2 = _switched_exponential(c[i] - 1.0, ai, bi)
        psi += w
        dpsi[i] += w1
        d2psi[i, i] += w2
    afs, bfs = prm[I_AFS], prm[I_BFS]
    i8 = c[3]
    x = math.exp(bfs * i8 * i8)
    psi += afs / (2.0 * bfs) * (x - 1.0)
    dpsi[3] = afs * i8 * x
    d2psi[3, 3] = afs * x * (1.0 + 2.0 * bfs * i8 * i8)
    return psi
