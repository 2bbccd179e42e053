"""BDDC for the u-p mechanics (``-mech_pc_type bddc``, run/mech_scalable.opts).

PCBDDC (balancing domain decomposition by constraints) needs the Jacobian unassembled
across ranks: a MATIS, in which each rank holds the matrix of its own cells over its local
dofs (owned and ghost) and the global operator is the sum of the ranks' matrices through the
space's local-to-global map.  The same element loops fill it (plexem.fem.assembly inserts
through MatSetValuesLocal into any matrix type), so nothing here knows the law.  Each rank is
one subdomain: BDDC factorises its interior ("Dirichlet") and its floating ("Neumann")
problem, and a coarse problem couples the subdomains through primal constraints on the
interface (vertices, edges and faces; on faces the rigid-body modes of the displacement, its
near-null space).  The Krylov iterations grow like (1 + log(H/h))^2 in the subdomain size H
over the element size h, not like the condition number of the Jacobian.

The P0 pressure is interior to each subdomain (a cell belongs to one rank).  A subdomain that
touches no traction-free boundary would have a singular interior problem (the constant
pressure on it is not seen by the interior displacement); PETSc's benign-subspace trick
(``-pc_bddc_benign_trick``, given the fields by PCBDDCSetDofsSplitting below) changes the
pressure basis so that this constant goes into the coarse space.  It is active on exactly
those subdomains (PETSc checks that B^T 1_p vanishes on the subdomain's interior dofs).
"""

import numpy as np

from plexem import options
from plexem.petsc import init

PETSc = init()


def is_bddc(pc):
    """Whether ``pc`` is a PCBDDC (the Jacobian must then be a MATIS)."""
    return pc.getType() == PETSc.PC.Type.BDDC


def configure(snes, space, jacobian, is_fields, displacement_modes, prefix, coordinates):
    """Make the Jacobian of ``snes`` a MATIS of ``space`` (assembled by ``jacobian``, the
    SNES Jacobian callback) and tell its PCBDDC the fields (``is_fields``: global ISs, the
    pressure last, as the benign trick expects) and the near-null space
    (``displacement_modes``: per mode, the owned entries of the displacement dofs, in the
    order of ``is_fields[0]``, the 3 translations first; zero on the pressure), all of it
    or its translations only (``-<prefix>bddc_near_null_space rigid|translations``: PCBDDC
    builds its constraints from it), and the positions of the owned dofs (``coordinates``,
    owned dofs x 3), which ``-pc_bddc_corner_selection`` uses.  Returns the MATIS."""
    mat = space.create_matrix("is")
    mat.setOptionsPrefix(prefix)
    pc = snes.getKSP().getPC()
    pc.setBDDCDofsSplitting(list(is_fields))
    pc.setCoordinates(coordinates)
    kept = options.get_string(prefix + "bddc_near_null_space", "rigid",
                              choices=("rigid", "translations"))
    if kept == "translations":
        displacement_modes = displacement_modes[:3]
    mat.setNearNullSpace(_full_space_modes(mat, is_fields[0], displacement_modes))
    snes.setJacobian(jacobian, mat, mat)
    return mat


def _full_space_modes(mat, is_displacement, modes):
    """A MatNullSpace of the vectors equal to ``modes`` on the displacement dofs and 0 on
    the others (orthonormal if ``modes`` are)."""
    rstart = mat.getOwnershipRange()[0]
    rows = np.asarray(is_displacement.getIndices()) - rstart
    vecs = []
    for m in modes:
        v = mat.createVecLeft()
        v.zeroEntries()
        v.getArray()[rows] = m
        vecs.append(v)
    return PETSc.NullSpace().create(vectors=vecs, comm=mat.comm)


__all__ = ["configure", "is_bddc"]
