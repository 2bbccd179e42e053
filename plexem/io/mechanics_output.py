"""Mechanics fields for ParaView: displacement (vertex, "Warp By Vector" on it), pressure,
Kirchhoff stress Pi, J and the fibre stretch sqrt(I4f) per cell."""

from plexem.io.xdmf import XDMFWriter


def mechanics_fields(solver):
    """{name: (location, array)} of a MechanicsSolver's current state."""
    cf = solver.cell_fields()
    return {"displacement": ("vertex", solver.displacement()),
            "pressure": ("cell", solver.pressure()[:, None]),
            "stress": ("cell", cf["stress"]),
            "J": ("cell", cf["J"][:, None]),
            "fibre_stretch": ("cell", cf["fibre_stretch"][:, None])}


def write_mechanics(path, solver, time=0.0):
    """One step of the solver's fields to ``path`` (.xdmf + .h5)."""
    with XDMFWriter(path, solver.mesh) as out:
        out.write(time, mechanics_fields(solver))
