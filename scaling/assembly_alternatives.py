"""Element loops of scaling/bench_assembly.py's insertion alternatives: a template
(plexem.fem.codegen), specialised with the benchmark's ``jacobian_kernel``.  They build whole
element matrices with plexem.fem.loops' point evaluation, so they compute what plexem's
jacobian_cells computes, and differ only in how the matrices reach PETSc.
"""

import numba
import numpy as np
from numba import types as _types

from plexem.fem.loops import point_geometry as _point
from plexem.fem.loops import point_values as _evaluate
from plexem.petsc import ADD_VALUES, IntType, mat_set_values_local
from plexem.slots import jacobian_kernel

_PINT = _types.int64 if IntType.itemsize == 8 else _types.int32
mat_set_values_blocked_local = _types.ExternalFunction(
    "MatSetValuesBlockedLocal",
    _types.int32(_types.voidptr, _PINT, _types.CPointer(_PINT), _PINT, _types.CPointer(_PINT),
                 _types.CPointer(_types.float64), _types.int32))


@numba.njit(cache=True, inline="always")
def _add_jacobian(ke, w, fam, off, stride, phi_q, gphi, g0, g1, g2, g3, tmp):
    """ke += w * sum over the nonzero blocks of g0..g3 (tmp: 8 x 3 scratch): plexem's
    _add_blocks in the element layout, for loops that build whole element matrices."""
    ncomp = fam.shape[0]
    for k in range(ncomp):
        nk = 8 if fam[k] == 0 else 1
        for l in range(ncomp):
            nl = 8 if fam[l] == 0 else 1
            # g3: test gradient x trial gradient (only Q1 x Q1 blocks can be nonzero).
            if nk == 8 and nl == 8:
                nz = False
                for d in range(3):
                    for e in range(3):
                        if g3[k, l, d, e] != 0.0:
                            nz = True
                if nz:
                    for a_ in range(8):
                        for e in range(3):
                            tmp[a_, e] = (gphi[a_, 0] * g3[k, l, 0, e]
                                          + gphi[a_, 1] * g3[k, l, 1, e]
                                          + gphi[a_, 2] * g3[k, l, 2, e])
                    for a_ in range(8):
                        ra = off[k] + a_ * stride[k]
                        for b in range(8):
                            ke[ra, off[l] + b * stride[l]] += w * (
                                tmp[a_, 0] * gphi[b, 0] + tmp[a_, 1] * gphi[b, 1]
                                + tmp[a_, 2] * gphi[b, 2])
            # g2: test gradient x trial value.
            if nk == 8:
                nz = g2[k, l, 0] != 0.0 or g2[k, l, 1] != 0.0 or g2[k, l, 2] != 0.0
                if nz:
                    for a_ in range(8):
                        t = gphi[a_, 0] * g2[k, l, 0] + gphi[a_, 1] * g2[k, l, 1] \
                            + gphi[a_, 2] * g2[k, l, 2]
                        ra = off[k] + a_ * stride[k]
                        for b in range(nl):
                            pb = phi_q[b] if nl == 8 else 1.0
                            ke[ra, off[l] + b * stride[l]] += w * t * pb
            # g1: test value x trial gradient.
            if nl == 8:
                nz = g1[k, l, 0] != 0.0 or g1[k, l, 1] != 0.0 or g1[k, l, 2] != 0.0
                if nz:
                    for b in range(8):
                        t = gphi[b, 0] * g1[k, l, 0] + gphi[b, 1] * g1[k, l, 1] \
                            + gphi[b, 2] * g1[k, l, 2]
                        cb = off[l] + b * stride[l]
                        for a_ in range(nk):
                            pa = phi_q[a_] if nk == 8 else 1.0
                            ke[off[k] + a_ * stride[k], cb] += w * pa * t
            # g0: values.
            if g0[k, l] != 0.0:
                for a_ in range(nk):
                    pa = phi_q[a_] if nk == 8 else 1.0
                    for b in range(nl):
                        pb = phi_q[b] if nl == 8 else 1.0
                        ke[off[k] + a_ * stride[k], off[l] + b * stride[l]] += (
                            w * g0[k, l] * pa * pb)


@numba.njit(cache=True, inline="always")
def _scratch(ncomp, ndof, naux):
    """Work arrays of one element: the same as jacobian_cells allocates."""
    return (np.empty(ndof), np.empty((8, 3)), np.empty((8, 3)), np.empty((8, 3)), np.empty(3),
            np.empty(ncomp), np.empty((ncomp, 3)), np.empty(naux), np.empty((naux, 3)),
            np.zeros((ncomp, ncomp)), np.zeros((ncomp, ncomp, 3)), np.zeros((ncomp, ncomp, 3)),
            np.zeros((ncomp, ncomp, 3, 3)))


@numba.njit(cache=True, inline="always")
def _element(c, ke, s, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
             invj, wdet, aux_n, aux_c, aux_q, consts):
    """ke = element Jacobian of cell c: the body of jacobian_cells, without the insertion."""
    ue, xc, gphi, tmp, x, u, gu, a, ga, g0, g1, g2, g3 = s
    ndof = cell_dofs.shape[1]
    cv = cell_vertices[c]
    for i in range(ndof):
        ue[i] = uloc[cell_dofs[c, i]]
    ke[:, :] = 0.0
    for b in range(8):
        for i in range(3):
            xc[b, i] = coords[cv[b], i]
    for q in range(phi.shape[0]):
        _point(xc, phi[q], gphi, dphi[q], invj[c, q], x)
        _evaluate(c, q, ue, fam, off, stride, phi[q], gphi, aux_n, aux_c, aux_q, cv,
                  u, gu, a, ga)
        jacobian_kernel(u, gu, a, ga, x, consts, g0, g1, g2, g3)
        _add_jacobian(ke, wdet[c, q], fam, off, stride, phi[q], gphi, g0, g1, g2, g3, tmp)


@numba.njit(cache=True)
def jacobian_compute_only(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi,
                          dphi, invj, wdet, aux_n, aux_c, aux_q, consts):
    """Element matrices of ``cells``, not inserted; returns a checksum of one data-dependent
    entry per cell, so every entry has to be computed."""
    ndof = cell_dofs.shape[1]
    s = _scratch(fam.shape[0], ndof, aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2])
    ke = np.empty((ndof, ndof))
    total = 0.0
    for ci in range(cells.shape[0]):
        _element(cells[ci], ke, s, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                 phi, dphi, invj, wdet, aux_n, aux_c, aux_q, consts)
        total += ke[ci % ndof, (7 * ci) % ndof]
    return total


@numba.njit(cache=True)
def jacobian_batch(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
                   invj, wdet, aux_n, aux_c, aux_q, consts, out):
    """out[k] = element matrix of cells[k]."""
    ndof = cell_dofs.shape[1]
    s = _scratch(fam.shape[0], ndof, aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2])
    for ci in range(cells.shape[0]):
        _element(cells[ci], out[ci], s, cell_dofs, cell_vertices, coords, uloc, fam, off,
                 stride, phi, dphi, invj, wdet, aux_n, aux_c, aux_q, consts)


@numba.njit(cache=True)
def insert_batch(rows, ke, mat):
    """MatSetValuesLocal(mat, rows[k], rows[k], ke[k], ADD_VALUES) for every k."""
    ndof = rows.shape[1]
    ierr = 0
    for k in range(rows.shape[0]):
        ierr |= mat_set_values_local(mat, ndof, rows[k].ctypes, ndof, rows[k].ctypes,
                                     ke[k].ctypes, ADD_VALUES)
    return ierr


@numba.njit(cache=True)
def jacobian_cells_blocked(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                           phi, dphi, invj, wdet, aux_n, aux_c, aux_q, consts, node_dofs, mat):
    """jacobian_cells inserting 3x3 (ncomp x ncomp) node blocks: MatSetValuesBlockedLocal
    with the local block (node) indices ``node_dofs[c]``."""
    ndof = cell_dofs.shape[1]
    nb = node_dofs.shape[1]
    s = _scratch(fam.shape[0], ndof, aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2])
    ke = np.empty((ndof, ndof))
    ierr = 0
    for ci in range(cells.shape[0]):
        c = cells[ci]
        _element(c, ke, s, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
                 invj, wdet, aux_n, aux_c, aux_q, consts)
        rows = node_dofs[c]
        ierr |= mat_set_values_blocked_local(mat, nb, rows.ctypes, nb, rows.ctypes, ke.ctypes,
                                             ADD_VALUES)
    return ierr
