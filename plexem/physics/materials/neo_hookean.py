"""Incompressible neo-Hookean law: Psi = mu/2 (I1E - 3) (the pressure carries J = 1)."""

import numba

from plexem.physics.parameters import ParameterSet

NAME = "neo_hookean"
PARAMETERS = ParameterSet("neohookean_", [
    ("mu", 1.0, "kPa", "shear modulus"),
])
I_MU = 0


def validate(values):
    """Raise ValueError naming the option unless mu > 0."""
    if not values["mu"] > 0.0:
        raise ValueError(f"-neohookean_mu: the shear modulus must be positive, got "
                         f"{values['mu']:g} kPa")


@numba.njit(cache=True, inline="always")
def energy(c, prm, dpsi, d2psi):
    """Psi = mu/2 (c_ff + c_ss + c_nn - 3), filling dpsi = dPsi/dc and d2psi = 0 (c: the
    frame components of C_E, plexem.physics.materials; prm: PARAMETERS' array)."""
    mu = prm[I_MU]
    for i in range(6):
        dpsi[i] = 0.5 * mu if i < 3 else 0.0
        for j in range(6):
            d2psi[i, j] = 0.0
    return 0.5 * mu * (c[0] + c[1] + c[2] - 3.0)
