"""Temperature fields T(x) in degC (given, not solved; docs/model.md "Temperature fields").

    uniform        T = T_value
    sheet_gradient T_II  = [40 y + 34 (6.72 - y)] / 6.72
    radial         T_III = [40 r + 34 (R - r)] / R,  r = sqrt(x^2 + y^2),  R = 6.72 sqrt(2)
    cold_spot      T = 37 - 3 exp(-[(x - 3)^2 + y^2 + z^2] / 3)
                   (the paper prints (x - 3)^3, a typo: a cube sends T to -infinity)
A field can also be read from an HDF5/XDMF file (plexem.io); see the EP solver.
Each function maps an (n x 3) array of reference coordinates (cm) to n temperatures.
"""

import numpy as np

SLAB_WIDTH = 6.72  # cm, the scroll-wave slab of the paper's section 4.3


def uniform(x, value=37.0):
    return np.full(len(x), float(value))


def sheet_gradient(x, value=None):
    """T_II: 34 degC at y = 0 rising linearly to 40 degC at y = 6.72 cm."""
    y = np.asarray(x)[:, 1]
    return (40.0 * y + 34.0 * (SLAB_WIDTH - y)) / SLAB_WIDTH


def radial(x, value=None):
    """T_III: 34 degC on the z axis rising linearly with r to 40 degC at r = 6.72 sqrt 2."""
    x = np.asarray(x)
    r = np.hypot(x[:, 0], x[:, 1])
    big_r = SLAB_WIDTH * np.sqrt(2.0)
    return (40.0 * r + 34.0 * (big_r - r)) / big_r


def cold_spot(x, value=None):
    """The ventricle's cold spot: 3 degC below 37 at (3, 0, 0), Gaussian of width sqrt 3."""
    x = np.asarray(x)
    return 37.0 - 3.0 * np.exp(-((x[:, 0] - 3.0) ** 2 + x[:, 1] ** 2 + x[:, 2] ** 2) / 3.0)


FIELDS = {
    "uniform": uniform,
    "sheet_gradient": sheet_gradient,
    "radial": radial,
    "cold_spot": cold_spot,
}


def field(name, x, value=37.0):
    """T at points x for a named field; unknown names list the known ones."""
    if name not in FIELDS:
        raise ValueError(f"unknown temperature field '{name}' (known: "
                         f"{', '.join(sorted(FIELDS))}, file)")
    return FIELDS[name](x, value)
