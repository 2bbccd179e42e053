"""Source templates of the compiled assembly loops (specialised by plexem.fem.codegen).

The loops never know which law they integrate: they evaluate the solution and the
auxiliary fields at each quadrature point, call the pointwise kernel, and scatter.

Kernel signatures (PETSc's pointwise convention, all arrays preallocated by the loop):
  residual(u, gu, a, ga, x, k, f0, f1)        f0[c] against phi, f1[c, d] against dphi/dx_d
  jacobian(u, gu, a, ga, x, k, g0, g1, g2, g3)
      g0[c, e]       test value   x trial value
      g1[c, e, d]    test value   x trial d/dx_d
      g2[c, e, d]    test d/dx_d  x trial value
      g3[c, e, d, f] test d/dx_d  x trial d/dx_f
  boundary kernels take the outward unit normal n after x.
  functional(u, gu, a, ga, x, k) -> float
with u (ncomp), gu (ncomp x 3) the solution and its gradient, a (naux), ga (naux x 3) the
auxiliary fields (nodal Q1 aux interpolated, then per-cell aux, then per-point aux; only
the nodal part has gradients), x the physical point, k the constants array.
Kernels must overwrite every entry of their outputs (the loops zero nothing); blocks the
kernel leaves at zero are skipped in the element matrix, which keeps vector problems cheap.
"""

TEMPLATE = r'''
import numba
import numpy as np
from plexem.petsc import mat_set_values_local, ADD_VALUES


@numba.njit(cache=True, inline="always")
def _evaluate(c, q, ue, fam, off, stride, phi_q, gphi, aux_n, aux_c, aux_q, cv, u, gu, a, ga):
    """Solution and aux at point q of cell c (gphi: physical basis gradients)."""
    ncomp = fam.shape[0]
    for k in range(ncomp):
        if fam[k] == 0:
            s = 0.0
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            for b in range(8):
                v = ue[off[k] + b * stride[k]]
                s += phi_q[b] * v
                g0 += gphi[b, 0] * v
                g1 += gphi[b, 1] * v
                g2 += gphi[b, 2] * v
            u[k] = s
            gu[k, 0] = g0
            gu[k, 1] = g1
            gu[k, 2] = g2
        else:
            u[k] = ue[off[k]]
            gu[k, 0] = 0.0
            gu[k, 1] = 0.0
            gu[k, 2] = 0.0
    nn = aux_n.shape[1]
    for k in range(nn):
        s = 0.0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        for b in range(8):
            v = aux_n[cv[b], k]
            s += phi_q[b] * v
            g0 += gphi[b, 0] * v
            g1 += gphi[b, 1] * v
            g2 += gphi[b, 2] * v
        a[k] = s
        ga[k, 0] = g0
        ga[k, 1] = g1
        ga[k, 2] = g2
    nc = aux_c.shape[1]
    for k in range(nc):
        a[nn + k] = aux_c[c, k]
        ga[nn + k, 0] = 0.0
        ga[nn + k, 1] = 0.0
        ga[nn + k, 2] = 0.0
    for k in range(aux_q.shape[2]):
        a[nn + nc + k] = aux_q[c, q, k]
        ga[nn + nc + k, 0] = 0.0
        ga[nn + nc + k, 1] = 0.0
        ga[nn + nc + k, 2] = 0.0


@numba.njit(cache=True, inline="always")
def _point(xc, phi_q, gphi, dphi_q, invj_q, x):
    for i in range(3):
        s = 0.0
        for b in range(8):
            s += phi_q[b] * xc[b, i]
        x[i] = s
    for b in range(8):
        for d in range(3):
            gphi[b, d] = (dphi_q[b, 0] * invj_q[0, d] + dphi_q[b, 1] * invj_q[1, d]
                          + dphi_q[b, 2] * invj_q[2, d])


@numba.njit(cache=True, inline="always")
def _add_residual(re, w, fam, off, stride, phi_q, gphi, f0, f1):
    for k in range(fam.shape[0]):
        if fam[k] == 0:
            for b in range(8):
                re[off[k] + b * stride[k]] += w * (phi_q[b] * f0[k] + gphi[b, 0] * f1[k, 0]
                                                   + gphi[b, 1] * f1[k, 1]
                                                   + gphi[b, 2] * f1[k, 2])
        else:
            re[off[k]] += w * f0[k]


@numba.njit(cache=True, inline="always")
def _add_jacobian(ke, w, fam, off, stride, phi_q, gphi, g0, g1, g2, g3, tmp):
    """ke += w * sum over the nonzero blocks of g0..g3 (tmp: 8 x 3 scratch)."""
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
        cv = cell_vertices[c]
        for i in range(ndof):
            ue[i] = uloc[cell_dofs[c, i]]
            re[i] = 0.0
        for b in range(8):
            for i in range(3):
                xc[b, i] = coords[cv[b], i]
        for q in range(nq):
            _point(xc, phi[q], gphi, dphi[q], invj[c, q], x)
            _evaluate(c, q, ue, fam, off, stride, phi[q], gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            residual_kernel(u, gu, a, ga, x, consts, f0, f1)
            _add_residual(re, wdet[c, q], fam, off, stride, phi[q], gphi, f0, f1)
        for i in range(ndof):
            rloc[cell_dofs[c, i]] += re[i]


@numba.njit(cache=True)
def jacobian_cells(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
                   invj, wdet, aux_n, aux_c, aux_q, consts, mat):
    """MatSetValuesLocal(mat, cell dofs, cell dofs, element matrix, ADD_VALUES) per cell."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2]
    nq = phi.shape[0]
    ue = np.empty(ndof)
    ke = np.empty((ndof, ndof))
    xc = np.empty((8, 3))
    gphi = np.empty((8, 3))
    tmp = np.empty((8, 3))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    g0 = np.zeros((ncomp, ncomp))
    g1 = np.zeros((ncomp, ncomp, 3))
    g2 = np.zeros((ncomp, ncomp, 3))
    g3 = np.zeros((ncomp, ncomp, 3, 3))
    ierr = 0
    for ci in range(cells.shape[0]):
        c = cells[ci]
        cv = cell_vertices[c]
        for i in range(ndof):
            ue[i] = uloc[cell_dofs[c, i]]
        ke[:, :] = 0.0
        for b in range(8):
            for i in range(3):
                xc[b, i] = coords[cv[b], i]
        for q in range(nq):
            _point(xc, phi[q], gphi, dphi[q], invj[c, q], x)
            _evaluate(c, q, ue, fam, off, stride, phi[q], gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            jacobian_kernel(u, gu, a, ga, x, consts, g0, g1, g2, g3)
            _add_jacobian(ke, wdet[c, q], fam, off, stride, phi[q], gphi, g0, g1, g2, g3, tmp)
        rows = cell_dofs[c]
        ierr |= mat_set_values_local(mat, ndof, rows.ctypes, ndof, rows.ctypes, ke.ctypes,
                                     ADD_VALUES)
    return ierr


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
        cv = cell_vertices[c]
        for i in range(ndof):
            ue[i] = uloc[cell_dofs[c, i]]
            re[i] = 0.0
        for b in range(8):
            for i in range(3):
                xc[b, i] = coords[cv[b], i]
        for q in range(nq):
            _point(xc, fphi[lf, q], gphi, fdphi[lf, q], finvj[k, q], x)
            _evaluate(c, 0, ue, fam, off, stride, fphi[lf, q], gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            boundary_residual_kernel(u, gu, a, ga, x, fnormal[k, q], consts, f0, f1)
            _add_residual(re, fda[k, q], fam, off, stride, fphi[lf, q], gphi, f0, f1)
        for i in range(ndof):
            rloc[cell_dofs[c, i]] += re[i]


@numba.njit(cache=True)
def jacobian_faces(fcells, lfaces, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                   fphi, fdphi, finvj, fda, fnormal, aux_n, aux_c, consts, mat):
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1]
    nq = fphi.shape[1]
    aux_q = np.zeros((1, 1, 0))
    ue = np.empty(ndof)
    ke = np.empty((ndof, ndof))
    xc = np.empty((8, 3))
    gphi = np.empty((8, 3))
    tmp = np.empty((8, 3))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    g0 = np.zeros((ncomp, ncomp))
    g1 = np.zeros((ncomp, ncomp, 3))
    g2 = np.zeros((ncomp, ncomp, 3))
    g3 = np.zeros((ncomp, ncomp, 3, 3))
    ierr = 0
    for k in range(fcells.shape[0]):
        c = fcells[k]
        lf = lfaces[k]
        cv = cell_vertices[c]
        for i in range(ndof):
            ue[i] = uloc[cell_dofs[c, i]]
        ke[:, :] = 0.0
        for b in range(8):
            for i in range(3):
                xc[b, i] = coords[cv[b], i]
        for q in range(nq):
            _point(xc, fphi[lf, q], gphi, fdphi[lf, q], finvj[k, q], x)
            _evaluate(c, 0, ue, fam, off, stride, fphi[lf, q], gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            boundary_jacobian_kernel(u, gu, a, ga, x, fnormal[k, q], consts, g0, g1, g2, g3)
            _add_jacobian(ke, fda[k, q], fam, off, stride, fphi[lf, q], gphi, g0, g1, g2, g3,
                          tmp)
        rows = cell_dofs[c]
        ierr |= mat_set_values_local(mat, ndof, rows.ctypes, ndof, rows.ctypes, ke.ctypes,
                                     ADD_VALUES)
    return ierr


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
        cv = cell_vertices[c]
        for i in range(ndof):
            ue[i] = uloc[cell_dofs[c, i]]
        for b in range(8):
            for i in range(3):
                xc[b, i] = coords[cv[b], i]
        for q in range(nq):
            _point(xc, phi[q], gphi, dphi[q], invj[c, q], x)
            _evaluate(c, q, ue, fam, off, stride, phi[q], gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            total += wdet[c, q] * functional_kernel(u, gu, a, ga, x, consts)
    return total


@numba.njit(cache=True)
def functional_faces(fcells, lfaces, cell_dofs, cell_vertices, coords, uloc, fam, off, stride,
                     fphi, fdphi, finvj, fda, fnormal, aux_n, aux_c, consts):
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
        cv = cell_vertices[c]
        for i in range(ndof):
            ue[i] = uloc[cell_dofs[c, i]]
        for b in range(8):
            for i in range(3):
                xc[b, i] = coords[cv[b], i]
        for q in range(nq):
            _point(xc, fphi[lf, q], gphi, fdphi[lf, q], finvj[k, q], x)
            _evaluate(c, 0, ue, fam, off, stride, fphi[lf, q], gphi, aux_n, aux_c, aux_q, cv,
                      u, gu, a, ga)
            total += fda[k, q] * boundary_functional_kernel(u, gu, a, ga, x, fnormal[k, q],
                                                            consts)
    return total
'''
