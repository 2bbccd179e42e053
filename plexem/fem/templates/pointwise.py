"""Assembly loops over pointwise kernels of PETSc's signature (plexem.fem.loops): a template,
specialised per kernel by plexem.fem.codegen, which binds the slots imported below.

Entry points (all of them with the arguments plexem.fem.assembly.Form passes):
  residual_cells, jacobian_cells, jacobian_cells_aij    residual_kernel, jacobian_kernel
  residual_faces, jacobian_faces, jacobian_faces_aij    boundary_residual_kernel,
                                                        boundary_jacobian_kernel
  functional_cells, functional_faces                    functional_kernel,
                                                        boundary_functional_kernel
The ``*_aij`` loops add element matrices in any of the modes of plexem.fem.loops.
"""

import numba
import numpy as np

from plexem.fem.loops import (
    INSERT_LOCAL,
    MISSING,
    NO_MAP,
    _add_blocks,
    _add_residual,
    _aux_t,
    _basis_t,
    _corners,
    _evaluate,
    _gather,
    _jacobian_scratch,
    _point,
    _position,
    _solution_t,
    add_element,
    element_layout,
)
from plexem.slots import (
    boundary_functional_kernel,
    boundary_jacobian_kernel,
    boundary_jacobian_kernel_reads,
    boundary_residual_kernel,
    functional_kernel,
    jacobian_kernel,
    jacobian_kernel_reads,
    residual_kernel,
)
from plexem.views import row, row2, unowned


@numba.njit(cache=True)
def residual_cells(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
                   invj, wdet, aux_n, aux_c, aux_q, consts, rloc):
    """rloc[cell dofs] += cell residuals over ``cells`` (all cells: cells = arange)."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2]
    nq = phi.shape[0]
    ue = np.empty(ndof)
    re = np.empty(ndof)
    xc = np.empty((8, 3))
    gphi = np.empty((8, 3))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    f0 = np.zeros(ncomp)
    f1 = np.zeros((ncomp, 3))
    for ci in range(cells.shape[0]):
        c = cells[ci]
        cv = row(cell_vertices, c)
        _gather(row(cell_dofs, c), uloc, ue)
        re[:] = 0.0
        _corners(cv, coords, xc)
        for q in range(nq):
            _point(xc, row(phi, q), gphi, row(dphi, q), row2(invj, c, q), x)
            _evaluate(c, q, ue, fam, off, stride, row(phi, q), gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            residual_kernel(unowned(u), unowned(gu), unowned(a), unowned(ga), unowned(x),
                            unowned(consts), unowned(f0), unowned(f1))
            _add_residual(re, wdet[c, q], fam, off, stride, row(phi, q), gphi, f0, f1)
        for i in range(ndof):
            rloc[cell_dofs[c, i]] += re[i]


# fastmath "contract" lets LLVM fuse the multiply-adds of the element matrices into FMAs
# (nothing else of fastmath): about a tenth off the element computation.
@numba.njit(cache=True, fastmath={"contract"})
def jacobian_cells_aij(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi,
                       dphi, invj, wdet, aux_n, aux_c, aux_q, consts, mode, mat, rowl, cold,
                       colo, ia_d, ja_d, a_d, ia_o, ja_o, a_o, ghost, pos):
    """Element Jacobians of ``cells`` added to the matrix as ``mode`` says (module doc).

    INSERT_CSR returns the number of cells with rows owned elsewhere, listed in ``ghost``,
    or MISSING; the other modes return the or-ed MatSetValuesLocal error codes.
    """
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2]
    nq = phi.shape[0]
    comp, node, point = element_layout(fam, off, stride, ndof)
    (ue, kb, active, ke, rows, first, rep, rel, xc, tb, x, u, gu, a, ga, g0, g1, g2,
     g3) = _jacobian_scratch(ncomp, ndof, naux, mode, cell_dofs.dtype)
    # What the kernel reads (codegen.kernel_reads; constants): the rest is never computed.
    reads_u, reads_gu, reads_a, reads_ga, reads_x = jacobian_kernel_reads[:5]
    out = 0
    for ci in range(cells.shape[0]):
        c = cells[ci]
        cv = row(cell_vertices, c)
        dofs = row(cell_dofs, c)
        if reads_u or reads_gu:
            _gather(dofs, uloc, ue)
        if reads_x:
            _corners(cv, coords, xc)
        active[:, :] = False
        for q in range(nq):
            if reads_x:
                _position(xc, row(phi, q), x)
            _basis_t(row(phi, q), row(dphi, q), row2(invj, c, q), tb)
            if reads_u or reads_gu:
                _solution_t(ue, fam, off, stride, tb, u, gu, reads_u, reads_gu)
            if reads_a or reads_ga:
                _aux_t(c, q, tb, aux_n, aux_c, aux_q, cv, a, ga, reads_a, reads_ga)
            jacobian_kernel(unowned(u), unowned(gu), unowned(a), unowned(ga), unowned(x),
                            unowned(consts), unowned(g0), unowned(g1), unowned(g2), unowned(g3))
            _add_blocks(kb, active, wdet[c, q], fam, tb, g0, g1, g2, g3)
        out = add_element(mode, mat, c, ci, out, dofs, unowned(fam), unowned(off),
                          unowned(stride), unowned(kb), unowned(active), unowned(comp),
                          unowned(node), unowned(point), unowned(ke), unowned(rows),
                          unowned(first), unowned(rep), unowned(rel), unowned(rowl),
                          unowned(cold), unowned(colo), unowned(ia_d), unowned(ja_d),
                          unowned(a_d), unowned(ia_o), unowned(ja_o), unowned(a_o),
                          unowned(ghost), unowned(pos))
        if out == MISSING:
            return MISSING
    return out


@numba.njit(cache=True)
def jacobian_cells(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
                   invj, wdet, aux_n, aux_c, aux_q, consts, mat):
    """MatSetValuesLocal(mat, cell dofs, cell dofs, element matrix, ADD_VALUES) per cell."""
    ei = np.zeros(0, dtype=cell_dofs.dtype)
    return jacobian_cells_aij(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                              phi, dphi, invj, wdet, aux_n, aux_c, aux_q, consts,
                              np.int64(INSERT_LOCAL), mat, ei, ei, ei, ei, ei, np.zeros(0), ei,
                              ei, np.zeros(0), np.zeros(0, dtype=np.int64), NO_MAP)


@numba.njit(cache=True)
def residual_faces(fcells, lfaces, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                   fphi, fdphi, finvj, fda, fnormal, aux_n, aux_c, consts, rloc):
    """Boundary-face residuals: like residual_cells, on the Gauss points of faces."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1]
    nq = fphi.shape[1]
    aux_q = np.zeros((1, 1, 0))
    ue = np.empty(ndof)
    re = np.empty(ndof)
    xc = np.empty((8, 3))
    gphi = np.empty((8, 3))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    f0 = np.zeros(ncomp)
    f1 = np.zeros((ncomp, 3))
    for k in range(fcells.shape[0]):
        c = fcells[k]
        lf = lfaces[k]
        cv = row(cell_vertices, c)
        _gather(row(cell_dofs, c), uloc, ue)
        re[:] = 0.0
        _corners(cv, coords, xc)
        for q in range(nq):
            _point(xc, row2(fphi, lf, q), gphi, row2(fdphi, lf, q), row2(finvj, k, q), x)
            _evaluate(c, 0, ue, fam, off, stride, row2(fphi, lf, q), gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            boundary_residual_kernel(unowned(u), unowned(gu), unowned(a), unowned(ga), unowned(x),
                                     row2(fnormal, k, q), unowned(consts), unowned(f0),
                                     unowned(f1))
            _add_residual(re, fda[k, q], fam, off, stride, row2(fphi, lf, q), gphi, f0, f1)
        for i in range(ndof):
            rloc[cell_dofs[c, i]] += re[i]


@numba.njit(cache=True, fastmath={"contract"})
def jacobian_faces_aij(fcells, lfaces, cell_dofs, cell_vertices, coords, uloc, fam, off,
                       stride, fphi, fdphi, finvj, fda, fnormal, aux_n, aux_c, consts, mode,
                       mat, rowl, cold, colo, ia_d, ja_d, a_d, ia_o, ja_o, a_o, ghost, pos):
    """Boundary-face Jacobians (of the faces' cells' dofs), added as ``mode`` says; like
    jacobian_cells_aij, with ``ghost`` listing face indices (into fcells)."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1]
    nq = fphi.shape[1]
    aux_q = np.zeros((1, 1, 0))
    comp, node, point = element_layout(fam, off, stride, ndof)
    (ue, kb, active, ke, rows, first, rep, rel, xc, tb, x, u, gu, a, ga, g0, g1, g2,
     g3) = _jacobian_scratch(ncomp, ndof, naux, mode, cell_dofs.dtype)
    reads_u, reads_gu, reads_a, reads_ga, reads_x = boundary_jacobian_kernel_reads[:5]
    out = 0
    for k in range(fcells.shape[0]):
        c = fcells[k]
        lf = lfaces[k]
        cv = row(cell_vertices, c)
        dofs = row(cell_dofs, c)
        if reads_u or reads_gu:
            _gather(dofs, uloc, ue)
        if reads_x:
            _corners(cv, coords, xc)
        active[:, :] = False
        for q in range(nq):
            if reads_x:
                _position(xc, row2(fphi, lf, q), x)
            _basis_t(row2(fphi, lf, q), row2(fdphi, lf, q), row2(finvj, k, q), tb)
            if reads_u or reads_gu:
                _solution_t(ue, fam, off, stride, tb, u, gu, reads_u, reads_gu)
            if reads_a or reads_ga:
                _aux_t(c, 0, tb, aux_n, aux_c, aux_q, cv, a, ga, reads_a, reads_ga)
            boundary_jacobian_kernel(unowned(u), unowned(gu), unowned(a), unowned(ga), unowned(x),
                                     row2(fnormal, k, q), unowned(consts), unowned(g0),
                                     unowned(g1), unowned(g2), unowned(g3))
            _add_blocks(kb, active, fda[k, q], fam, tb, g0, g1, g2, g3)
        out = add_element(mode, mat, k, k, out, dofs, unowned(fam), unowned(off),
                          unowned(stride), unowned(kb), unowned(active), unowned(comp),
                          unowned(node), unowned(point), unowned(ke), unowned(rows),
                          unowned(first), unowned(rep), unowned(rel), unowned(rowl),
                          unowned(cold), unowned(colo), unowned(ia_d), unowned(ja_d),
                          unowned(a_d), unowned(ia_o), unowned(ja_o), unowned(a_o),
                          unowned(ghost), unowned(pos))
        if out == MISSING:
            return MISSING
    return out


@numba.njit(cache=True)
def jacobian_faces(fcells, lfaces, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                   fphi, fdphi, finvj, fda, fnormal, aux_n, aux_c, consts, mat):
    """MatSetValuesLocal of each boundary face's Jacobian (over its cell's dofs)."""
    ei = np.zeros(0, dtype=cell_dofs.dtype)
    return jacobian_faces_aij(fcells, lfaces, cell_dofs, cell_vertices, coords, uloc, fam, off,
                              stride, fphi, fdphi, finvj, fda, fnormal, aux_n, aux_c, consts,
                              np.int64(INSERT_LOCAL), mat, ei, ei, ei, ei, ei, np.zeros(0), ei,
                              ei, np.zeros(0), np.zeros(0, dtype=np.int64), NO_MAP)


@numba.njit(cache=True)
def functional_cells(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi,
                     dphi, invj, wdet, aux_n, aux_c, aux_q, consts):
    """Sum over ``cells`` of the integral of functional_kernel."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2]
    nq = phi.shape[0]
    ue = np.empty(ndof)
    xc = np.empty((8, 3))
    gphi = np.empty((8, 3))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    total = 0.0
    for ci in range(cells.shape[0]):
        c = cells[ci]
        cv = row(cell_vertices, c)
        _gather(row(cell_dofs, c), uloc, ue)
        _corners(cv, coords, xc)
        for q in range(nq):
            _point(xc, row(phi, q), gphi, row(dphi, q), row2(invj, c, q), x)
            _evaluate(c, q, ue, fam, off, stride, row(phi, q), gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            total += wdet[c, q] * functional_kernel(unowned(u), unowned(gu), unowned(a),
                                                    unowned(ga), unowned(x), unowned(consts))
    return total


@numba.njit(cache=True)
def functional_faces(fcells, lfaces, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                     fphi, fdphi, finvj, fda, fnormal, aux_n, aux_c, consts):
    """Sum over the faces of the integral of boundary_functional_kernel."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1]
    nq = fphi.shape[1]
    aux_q = np.zeros((1, 1, 0))
    ue = np.empty(ndof)
    xc = np.empty((8, 3))
    gphi = np.empty((8, 3))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    total = 0.0
    for k in range(fcells.shape[0]):
        c = fcells[k]
        lf = lfaces[k]
        cv = row(cell_vertices, c)
        _gather(row(cell_dofs, c), uloc, ue)
        _corners(cv, coords, xc)
        for q in range(nq):
            _point(xc, row2(fphi, lf, q), gphi, row2(fdphi, lf, q), row2(finvj, k, q), x)
            _evaluate(c, 0, ue, fam, off, stride, row2(fphi, lf, q), gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            total += fda[k, q] * boundary_functional_kernel(unowned(u), unowned(gu), unowned(a),
                                                            unowned(ga), unowned(x),
                                                            row2(fnormal, k, q),
                                                            unowned(consts))
    return total
