"""Strain-energy laws of the passive myocardium, one file per law, and their registry.

Every law is written once as a function of the six components of the *elastic* right
Cauchy-Green tensor C_E = F_A^-T C F_A^-1 in the material frame (f0, s0, n0),

    c = (C_E:ff, C_E:ss, C_E:nn, C_E:fs, C_E:fn, C_E:sn),

treated as six independent numbers: ``energy(c, prm, dpsi, d2psi)`` returns Psi and fills
dPsi/dc (6) and d2Psi/dc2 (6 x 6).  plexem.physics.hyperelasticity turns those into the
Kirchhoff stress and its consistent tangent for any law (each c_k is linear in C), and the
active strain enters only through c (paper eqs. (2.1)-(2.2); docs/model.md "Active strain").
"""

from plexem.physics.materials import guccione, holzapfel_ogden, neo_hookean

MATERIALS = {m.NAME: m for m in (holzapfel_ogden, neo_hookean, guccione)}


def get(name):
    """The module of material ``name``; unknown names list the known ones."""
    if name not in MATERIALS:
        raise KeyError(f"unknown material '{name}' (known: {', '.join(sorted(MATERIALS))})")
    return MATERIALS[name]


def parameter_array(material, values=None):
    """The constants array of ``material`` from its defaults and ``values`` (name -> value),
    after the law's own checks (material.validate raises ValueError naming the option)."""
    vals = material.PARAMETERS.values(values)
    material.validate(vals)
    return material.PARAMETERS.array(vals)
