"""Values and gradients of a FunctionSpace's Q1 fields at the quadrature points of every cell.

What one solver hands another on the same mesh: the mechanics' displacement gradient at the
Gauss points where the EP diffusion integrates D(v, F), or the EP's xi where the mechanics
needs it.  The geometry (J^-1 per cell and point) is the space's own (plexem.fem.assembly),
so a field is evaluated exactly where the forms of that space integrate.
"""

import numba
import numpy as np

from plexem.fem.assembly import geometry_of


@numba.njit(cache=True)
def _gradients(cell_dofs, comps, off, stride, uloc, invj, dphi, out):
    """out[c, q, k, d] = d u_comps[k] / dx_d at point q of cell c (Q1 components)."""
    nc, nq = invj.shape[0], invj.shape[1]
    g = np.empty(3)
    for c in range(nc):
        for q in range(nq):
            for kk in range(comps.shape[0]):
                k = comps[kk]
                g[0] = 0.0
                g[1] = 0.0
                g[2] = 0.0
                for b in range(8):
                    v = uloc[cell_dofs[c, off[k] + b * stride[k]]]
                    for j in range(3):
                        g[j] += v * dphi[q, b, j]
                # Physical gradient: J^-T times the reference one.
                for d in range(3):
                    out[c, q, kk, d] = (invj[c, q, 0, d] * g[0] + invj[c, q, 1, d] * g[1]
                                        + invj[c, q, 2, d] * g[2])


@numba.njit(cache=True)
def _values(cell_dofs, comps, off, stride, uloc, phi, out):
    """out[c, q, k] = u_comps[k] at point q of cell c (Q1 components)."""
    nc, nq = out.shape[0], phi.shape[0]
    for c in range(nc):
        for q in range(nq):
            for kk in range(comps.shape[0]):
                k = comps[kk]
                s = 0.0
                for b in range(8):
                    s += uloc[cell_dofs[c, off[k] + b * stride[k]]] * phi[q, b]
                out[c, q, kk] = s


def _components(space, field):
    """The component indices of a Q1 field of ``space`` (by name)."""
    index = space.field_index(field)
    first = sum(f.ncomp for f in space.fields[:index])
    f = space.fields[index]
    if f.family != "Q1":
        raise ValueError(f"field '{field}' of {space.name} is {f.family}, not Q1")
    return np.arange(first, first + f.ncomp, dtype=np.int64)


def gradients_at_points(space, local_array, field, quadrature_order=None):
    """(ncells, nq, ncomp, 3) gradients of Q1 field ``field`` of a local (ghosted, Cartesian)
    array of ``space`` at the Gauss points of ``quadrature_order`` points per direction
    (default the space's)."""
    geom = geometry_of(space, quadrature_order)
    comps = _components(space, field)
    out = np.empty((space.mesh.num_cells, geom.quadrature.points.shape[0], len(comps), 3))
    _gradients(space.cell_dofs, comps, space.comp_offset, space.comp_stride,
               np.asarray(local_array, dtype=np.float64), geom.invj, geom.quadrature.dphi, out)
    return out


def deformation_gradients_at_points(space, local_array, field="displacement"):
    """F = I + grad u of Q1 displacement field ``field`` at the space's Gauss points, as the
    EP's D(v, F) takes it: (ncells, nq, 9), row-major 3 x 3."""
    F = gradients_at_points(space, local_array, field) + np.eye(3)[None, None]
    return np.ascontiguousarray(F.reshape(F.shape[0], F.shape[1], 9))


def values_at_points(space, local_array, field, quadrature_order=None):
    """(ncells, nq, ncomp) values of Q1 field ``field`` at the Gauss points."""
    geom = geometry_of(space, quadrature_order)
    comps = _components(space, field)
    out = np.empty((space.mesh.num_cells, geom.quadrature.points.shape[0], len(comps)))
    _values(space.cell_dofs, comps, space.comp_offset, space.comp_stride,
            np.asarray(local_array, dtype=np.float64), geom.quadrature.phi, out)
    return out
