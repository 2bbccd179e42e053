"""Loops of a displacement (Q1, 3 components) - pressure (P0) formulation with a stress in P0
condensed cell by cell (plexem.fem.mixed has the method): a template, specialised by
plexem.fem.codegen.

Slots: ``residual_kernel(F, a, x, k, G, work)`` and ``jacobian_kernel(F, a, x, k, G, dG,
work)`` (the law's stress and its derivative), ``formulation`` (the module of the
formulation's pointwise functions, plexem.fem.mixed.FORMULATION_FUNCTIONS), ``PROJECTED``
(True: the stress projected on P0 per cell; False: at each point) and ``K_AUGMENTED`` (index
of the augmented-Lagrangian coefficient in the constants, -1: none; with PROJECTED False
only).  The entry points have the arguments of plexem.fem.templates.pointwise's, so
plexem.fem.assembly.Form runs them.
"""

import numba
import numpy as np

from plexem.fem.loops import (
    INSERT_LOCAL,
    MISSING,
    NO_MAP,
    _corners,
    _fields_at,
    _gather,
    _jacobian_scratch,
    _point_t,
    add_element,
    element_layout,
)
from plexem.slots import K_AUGMENTED, PROJECTED, formulation, jacobian_kernel, residual_kernel
from plexem.views import row, row2, unowned

# Size of the scratch array the loops give the kernels.
WORK_SIZE = 320
# Columns of cell_quantities' output: Pi (row-major 3 x 3), mean J, mean F (row-major).
OUT_PI, OUT_J, OUT_F, NOUT = 0, 9, 10, 19


@numba.njit(cache=True)
def residual_cells(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
                   invj, wdet, aux_n, aux_c, aux_q, consts, rloc):
    """rloc[cell dofs] += condensed residuals of ``cells`` (plexem.fem.mixed).

    Returns the smallest J = det F at the quadrature points (an inverted element has
    J <= 0), so the solver can reject the state."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2]
    nq = phi.shape[0]
    ue = np.empty(ndof)
    xc = np.empty((8, 3))
    tb = np.empty((4, 8))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    F = np.empty((3, 3))
    Finv = np.empty((3, 3))
    G = np.empty((3, 3))
    Pi = np.empty((3, 3))
    Pq = np.empty((3, 3))
    bbar = np.empty((8, 3))
    beta_q = np.empty((8, 3))
    work = np.empty(WORK_SIZE)
    re = np.zeros(ndof)
    sj = np.zeros((8, 3))
    gamma = consts[K_AUGMENTED] if K_AUGMENTED >= 0 else 0.0
    jmin = np.inf
    for ci in range(cells.shape[0]):
        c = cells[ci]
        cv = row(cell_vertices, c)
        dofs = row(cell_dofs, c)
        _gather(dofs, uloc, ue)
        _corners(cv, coords, xc)
        Pi[:, :] = 0.0
        bbar[:, :] = 0.0
        vol = 0.0
        jint = 0.0
        rp = 0.0
        for q in range(nq):
            _point_t(xc, row(phi, q), row(dphi, q), row2(invj, c, q), x, tb)
            _fields_at(c, q, ue, fam, off, stride, tb, aux_n, aux_c, aux_q, cv, u, gu, a, ga)
            J = formulation.kinematics(unowned(gu), unowned(F), unowned(Finv))
            residual_kernel(unowned(F), unowned(a), unowned(x), unowned(consts), unowned(G),
                            unowned(work))
            w = wdet[c, q]
            for b in range(8):
                for m in range(3):
                    beta_q[b, m] = formulation.spatial_gradient(unowned(Finv), tb[1, b], tb[2, b],
                                                                tb[3, b], m)
            if PROJECTED:
                for b in range(8):
                    for m in range(3):
                        bbar[b, m] += w * beta_q[b, m]
                for i in range(3):
                    for m in range(3):
                        Pi[i, m] += w * G[i, m]
            else:
                # Two-field variant: Pi beta at this point.
                formulation.total_stress(unowned(G), u[3] * J, unowned(Pq))
                for a_ in range(8):
                    for i in range(3):
                        s = 0.0
                        for m in range(3):
                            s += Pq[i, m] * beta_q[a_, m]
                        re[off[i] + a_ * stride[i]] += w * s
                        if K_AUGMENTED >= 0:  # a compile-time constant: no cost without
                            sj[a_, i] += formulation.constraint_derivative(w * J,
                                                                           beta_q[a_, i])
            vol += w
            jint += w * J
            rp -= w * formulation.constraint(J)
            jmin = min(jmin, J)
        if PROJECTED:
            # Pi_K = (int G)/|K| - p (int J)/|K| I (p is constant on the cell).
            p = u[3]
            for i in range(3):
                for m in range(3):
                    Pi[i, m] /= vol
            formulation.total_stress(unowned(Pi), p * jint / vol, unowned(Pi))
            for a_ in range(8):
                for i in range(3):
                    s = 0.0
                    for m in range(3):
                        s += Pi[i, m] * bbar[a_, m]
                    rloc[dofs[off[i] + a_ * stride[i]]] += s
        else:
            # Augmented Lagrangian: the pressure shifted by the cell's shift, whose stress
            # is -shift J I: + shift int J beta.
            shift = formulation.augmented_shift(gamma, jint, vol)
            for a_ in range(8):
                for i in range(3):
                    j = off[i] + a_ * stride[i]
                    rloc[dofs[j]] += re[j]
                    re[j] = 0.0
                    if K_AUGMENTED >= 0:
                        rloc[dofs[j]] += shift * sj[a_, i]
                        sj[a_, i] = 0.0
        rloc[dofs[off[3]]] += rp
    return jmin


@numba.njit(cache=True)
def cell_quantities(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi,
                    dphi, invj, wdet, aux_n, aux_c, aux_q, consts, out):
    """out[c] = (Pi_K row-major, mean J, mean F row-major) for ``cells``: columns OUT_PI,
    OUT_J, OUT_F."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2]
    nq = phi.shape[0]
    ue = np.empty(ndof)
    xc = np.empty((8, 3))
    tb = np.empty((4, 8))
    x = np.empty(3)
    u = np.empty(ncomp)
    gu = np.empty((ncomp, 3))
    a = np.empty(naux)
    ga = np.empty((naux, 3))
    F = np.empty((3, 3))
    Finv = np.empty((3, 3))
    G = np.empty((3, 3))
    work = np.empty(WORK_SIZE)
    for ci in range(cells.shape[0]):
        c = cells[ci]
        cv = row(cell_vertices, c)
        dofs = row(cell_dofs, c)
        _gather(dofs, uloc, ue)
        _corners(cv, coords, xc)
        for j in range(out.shape[1]):
            out[c, j] = 0.0
        vol = 0.0
        for q in range(nq):
            _point_t(xc, row(phi, q), row(dphi, q), row2(invj, c, q), x, tb)
            _fields_at(c, q, ue, fam, off, stride, tb, aux_n, aux_c, aux_q, cv, u, gu, a, ga)
            J = formulation.kinematics(unowned(gu), unowned(F), unowned(Finv))
            residual_kernel(unowned(F), unowned(a), unowned(x), unowned(consts), unowned(G),
                            unowned(work))
            w = wdet[c, q]
            vol += w
            out[c, OUT_J] += w * J
            for i in range(3):
                for m in range(3):
                    out[c, OUT_PI + 3 * i + m] += w * G[i, m]
                    out[c, OUT_F + 3 * i + m] += w * F[i, m]
        p = u[3]
        for j in range(out.shape[1]):
            out[c, j] /= vol
        for i in range(3):
            for m in range(3):
                G[i, m] = out[c, OUT_PI + 3 * i + m]
        formulation.total_stress(unowned(G), p * out[c, OUT_J], unowned(G))
        for i in range(3):
            for m in range(3):
                out[c, OUT_PI + 3 * i + m] = G[i, m]


@numba.njit(cache=True, fastmath={"contract"})
def jacobian_cells_aij(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi,
                       dphi, invj, wdet, aux_n, aux_c, aux_q, consts, mode, mat, rowl, cold,
                       colo, ia_d, ja_d, a_d, ia_o, ja_o, a_o, ghost, pos):
    """Condensed element Jacobians of ``cells`` added as ``mode`` says (see
    plexem.fem.loops; same return values)."""
    ncomp = fam.shape[0]
    ndof = cell_dofs.shape[1]
    naux = aux_n.shape[1] + aux_c.shape[1] + aux_q.shape[2]
    nq = phi.shape[0]
    comp, node, point = element_layout(fam, off, stride, ndof)
    (ue, kb, active, ke, rows, first, rep, rel, xc, tb, x, u, gu, a, ga, g0, g1, g2,
     g3) = _jacobian_scratch(ncomp, ndof, naux, mode, cell_dofs.dtype)
    F = np.empty((3, 3))
    Finv = np.empty((3, 3))
    G = np.empty((3, 3))
    dG = np.empty((3, 3, 3, 3))
    Pi = np.empty((3, 3))
    work = np.empty(WORK_SIZE)
    wq = np.empty(nq)
    jq = np.empty(nq)
    beta = np.empty((nq, 8, 3))
    gradn = np.empty((nq, 8, 3))
    dgq = np.empty((nq, 3, 3, 3, 3))
    sq = np.empty((nq, 3, 3))
    bbar = np.empty((8, 3))
    dpi = np.empty((8, 3, 3, 3))
    wbeta = np.empty((8, 3))
    tdg = np.empty((8, 3))
    pq = np.empty((3, 3))
    pfi = np.empty((3, 3))
    gradt = np.empty((3, 8))
    finvq = np.empty((nq, 3, 3))
    gamma = consts[K_AUGMENTED] if K_AUGMENTED >= 0 else 0.0
    out = 0
    for ci in range(cells.shape[0]):
        c = cells[ci]
        cv = row(cell_vertices, c)
        dofs = row(cell_dofs, c)
        _gather(dofs, uloc, ue)
        _corners(cv, coords, xc)
        Pi[:, :] = 0.0
        bbar[:, :] = 0.0
        vol = 0.0
        jint = 0.0
        for q in range(nq):
            _point_t(xc, row(phi, q), row(dphi, q), row2(invj, c, q), x, tb)
            _fields_at(c, q, ue, fam, off, stride, tb, aux_n, aux_c, aux_q, cv, u, gu, a, ga)
            J = formulation.kinematics(unowned(gu), unowned(F), unowned(Finv))
            jacobian_kernel(unowned(F), unowned(a), unowned(x), unowned(consts), unowned(G),
                            unowned(dG), unowned(work))
            w = wdet[c, q]
            wq[q] = w
            jq[q] = J
            for i in range(3):
                for m in range(3):
                    finvq[q, i, m] = Finv[i, m]
            for b in range(8):
                for m in range(3):
                    beta[q, b, m] = formulation.spatial_gradient(unowned(Finv), tb[1, b], tb[2, b],
                                                                 tb[3, b], m)
            for b in range(8):
                for m in range(3):
                    bbar[b, m] += w * beta[q, b, m]
                    gradn[q, b, m] = tb[1 + m, b]
            for i in range(3):
                for m in range(3):
                    Pi[i, m] += w * G[i, m]
                    sq[q, i, m] = G[i, m]
                    for kc in range(3):
                        for L in range(3):
                            dgq[q, i, m, kc, L] = dG[i, m, kc, L]
            vol += w
            jint += w * J
        p = u[3]
        jbar = jint / vol
        for i in range(3):
            for m in range(3):
                Pi[i, m] /= vol
        formulation.total_stress(unowned(Pi), p * jbar, unowned(Pi))
        if not PROJECTED:
            # Augmented Lagrangian (plexem.fem.mixed): the pressure seen by the stress is
            # shifted, and the derivative of the shift adds
            # augmented_shift_derivative (int J beta_a,i)(int J beta_b,k) below.
            p -= formulation.augmented_shift(gamma, jint, vol)
            # Two-field variant: every term at its own point.  With wb = w beta, the terms
            # of K[i, k, a, b] are sum_L T[a, i, k, L] dN_b/dX_L with T the tangent of the
            # first Piola stress against the test function (formulation.piola_tangent).
            # The element matrix of a hyperelastic law is symmetric, K[i, k, a, b] =
            # K[k, i, b, a] (major symmetry of dP/dF), so only the blocks i <= k are summed.
            for i in range(3):
                for kc in range(i, 3):
                    for a_ in range(8):
                        for b in range(8):
                            kb[i, kc, a_, b] = 0.0
                for a_ in range(8):
                    kb[i, 3, a_, 0] = 0.0
            for q in range(nq):
                w = wq[q]
                pj = p * jq[q]
                for a_ in range(8):
                    for m in range(3):
                        wbeta[a_, m] = w * beta[q, a_, m]
                for b in range(8):
                    for m in range(3):
                        gradt[m, b] = gradn[q, b, m]
                formulation.total_stress(row(sq, q), pj, unowned(pq))
                formulation.first_piola(unowned(pq), row(finvq, q), unowned(pfi))
                for i in range(3):
                    for kc in range(i, 3):
                        for a_ in range(8):
                            formulation.piola_tangent(row(wbeta, a_), row(dgq, q), unowned(pfi),
                                                      row(finvq, q), pj, i, kc, row(tdg, a_))
                        for a_ in range(8):
                            t0 = tdg[a_, 0]
                            t1 = tdg[a_, 1]
                            t2 = tdg[a_, 2]
                            for b in range(8):
                                kb[i, kc, a_, b] += t0 * gradt[0, b] + t1 * gradt[1, b] + \
                                    t2 * gradt[2, b]
                # The pressure column, -J beta (Pi has -p J I), and by the symmetry of the
                # formulation the pressure row, -d(J - 1)/du.
                for i in range(3):
                    for a_ in range(8):
                        kb[i, 3, a_, 0] -= formulation.constraint_derivative(jq[q],
                                                                             wbeta[a_, i])
            if gamma != 0.0:
                gv = formulation.augmented_shift_derivative(gamma, vol)
                for i in range(3):
                    for kc in range(i, 3):
                        for a_ in range(8):
                            t = gv * kb[i, 3, a_, 0]
                            for b in range(8):
                                kb[i, kc, a_, b] += t * kb[kc, 3, b, 0]
            for i in range(3):
                for kc in range(i + 1, 3):
                    for a_ in range(8):
                        for b in range(8):
                            kb[kc, i, b, a_] = kb[i, kc, a_, b]
                for a_ in range(8):
                    kb[3, i, 0, a_] = kb[i, 3, a_, 0]
            for i in range(3):
                for kc in range(4):
                    active[i, kc] = True
                    active[kc, i] = True
        # dPi_K[b, k]_im
        for b in range(8 if PROJECTED else 0):
            for kc in range(3):
                for i in range(3):
                    for m in range(3):
                        s = 0.0
                        for q in range(nq):
                            t = formulation.stress_derivative(
                                row(dgq, q), i, m, kc, gradn[q, b, 0], gradn[q, b, 1],
                                gradn[q, b, 2], p * jq[q], beta[q, b, kc])
                            s += wq[q] * t
                        dpi[b, kc, i, m] = s / vol
        for i in range(3 if PROJECTED else 0):
            for kc in range(3):
                for a_ in range(8):
                    for b in range(8):
                        s = (dpi[b, kc, i, 0] * bbar[a_, 0] + dpi[b, kc, i, 1] * bbar[a_, 1]
                             + dpi[b, kc, i, 2] * bbar[a_, 2])
                        for q in range(nq):
                            pb = (Pi[i, 0] * beta[q, b, 0] + Pi[i, 1] * beta[q, b, 1]
                                  + Pi[i, 2] * beta[q, b, 2])
                            s -= wq[q] * pb * beta[q, a_, kc]
                        kb[i, kc, a_, b] = s
                active[i, kc] = True
        for i in range(3 if PROJECTED else 0):
            for a_ in range(8):
                # The pressure column -(mean J) bbar and the row -int d(J - 1)/du.
                kb[i, 3, a_, 0] = -formulation.constraint_derivative(jbar, bbar[a_, i])
                s = 0.0
                for q in range(nq):
                    s -= formulation.constraint_derivative(wq[q] * jq[q], beta[q, a_, i])
                kb[3, i, 0, a_] = s
            active[i, 3] = True
            active[3, i] = True
        active[3, 3] = False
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
