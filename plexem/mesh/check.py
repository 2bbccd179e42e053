"""Mesh checks: every cell must have a positive Jacobian at every quadrature point."""

import numba
import numpy as np

from plexem.fem.geometry import det3, jacobian
from plexem.fem.reference import XI_NODES, Quadrature
from plexem.mesh.core import MeshError


@numba.njit(cache=True)
def _jacobian_determinants(coords, cell_vertices, dphi):
    """det J (ncells x npts) at the reference points of ``dphi``: the ``detj`` of
    plexem.fem.geometry.cell_geometry, computed the same way, without the inverse
    Jacobians (which would take 1.2 GB for a 100^3 box here)."""
    nc = cell_vertices.shape[0]
    nq = dphi.shape[0]
    detj = np.empty((nc, nq))
    xc = np.empty((8, 3))
    jac = np.empty((3, 3))
    for c in range(nc):
        for a in range(8):
            for i in range(3):
                xc[a, i] = coords[cell_vertices[c, a], i]
        for q in range(nq):
            jacobian(xc, dphi[q], jac)
            detj[c, q] = det3(jac)
    return detj


def check_jacobians(mesh, order=2):
    """Raise MeshError on every rank if some cell has det J <= 0 at a Gauss point or a vertex.

    The message names the first bad cell (global number) and its vertex coordinates.
    """
    quad = Quadrature(order)
    pts = np.vstack([quad.points, XI_NODES])
    from plexem.fem.reference import q1_basis

    _, dphi = q1_basis(pts)
    detj = _jacobian_determinants(mesh.coordinates, mesh.cell_vertices, dphi)
    bad = np.flatnonzero((detj <= 0).any(axis=1)) if mesh.num_cells else np.zeros(0, int)
    nbad = mesh.comm.allreduce(len(bad))
    if nbad:
        msg = None
        if len(bad):
            c = bad[0]
            verts = mesh.coordinates[mesh.cell_vertices[c]]
            vlist = "; ".join(f"({x:.6g}, {y:.6g}, {z:.6g})" for x, y, z in verts)
            msg = (f"{mesh.name}: {nbad} cell(s) with a non-positive Jacobian (inverted or "
                   f"degenerate); first: cell {int(mesh.cell_global[c])} (min det J = "
                   f"{detj[c].min():.3e}) with vertices {vlist}")
        msgs = [m for m in mesh.comm.allgather(msg) if m]
        raise MeshError(msgs[0])
