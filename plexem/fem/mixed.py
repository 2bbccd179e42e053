"""Compiled loops of the paper's three-field mechanics (Kirchhoff stress Pi in P0 symmetric
tensors, displacement u in Q1 vectors, pressure p in P0), with Pi eliminated cell by cell.

Paper eqs. (galerkin-Pi), (galerkin-u), (galerkin-p) (MODEL.md "Mechanics equations"):

    int_K [Pi - G(u) + p J I] : tau = 0     for all tau in P0 symmetric tensors,
    int Pi : grad(v) F^-T + boundary terms = 0,
    int (J - 1) q = 0.

Pi and tau are constant on each cell K, so the first equation gives Pi exactly,

    Pi_K = (1/|K|) int_K (G(u) - p J I),

and it is substituted into the second (no approximation: it is the elimination of a
cell-local block).  The condensed unknowns are u and p, laid out in a FunctionSpace with the
fields ``displacement`` (Q1, 3) and ``pressure`` (P0, 1), components 0..2 and 3.  With
beta_b = F^-T grad N_b (per quadrature point) and bbar_b = int_K beta_b:

    r_(a,i) = sum_m (Pi_K)_im bbar_(a,m),           r_p = -int_K (J - 1)

(the mass equation is negated so the saddle point is nearly symmetric).  The Jacobian:

    d r_(a,i)/d u_(b,k) = sum_m dPi_K[b,k]_im bbar_(a,m) - int_K (Pi_K beta_b)_i beta_(a,k),
    dPi_K[b,k]_im = (1/|K|) int_K [dG_im/dF_kL dN_b/dX_L - p J beta_(b,k) delta_im],
    d r_(a,i)/d p = -(int_K J / |K|) bbar_(a,i),   d r_p/d u_(b,k) = -int_K J beta_(b,k).

Why a two-field variant exists (TEMPLATE_TWO_FIELD, Pi = G - p J I at every quadrature
point, i.e. the classical Q1/P0 u-p element): with Pi constant per cell, the element
stiffness only sees the cell means of the linearised stress, so at a stress-free state
(Pi_K = 0, where the geometric term vanishes) it has rank at most 6 for 24 displacement
dofs, like one-point integration: the Q1 hourglass modes have no stiffness.  Measured on a
3 x 3 x 3 cube with symmetry planes and tractions (tests/test_mechanics.py): 18 of 171
singular values of the three-field Jacobian at rest are zero (1e-17), none of the
two-field one (smallest 2.2e-3, condition number 6.3e3).

Augmented Lagrangian (two-field only, ``with_augmented_lagrangian``): with gamma > 0 the
stress sees the pressure p - gamma e_K, e_K = (int_K (J - 1))/|K|, i.e. the energy gains
gamma/2 sum_K |K| e_K^2.  The P0 constraint makes every e_K zero at a solution, so the
solution is unchanged; the element Jacobian gains gamma/|K| (int_K J beta_a)(int_K J beta_b)
(a positive bulk stiffness for the displacement block's preconditioner).

The loops are those of plexem.fem.loops (same entry-point names and arguments, so
plexem.fem.assembly.Form runs them with ``template=TEMPLATE``) and never know the law: the
pointwise kernels are

    residual_kernel(F, a, x, k, G, work)          G = dPsi/dF F^T (3 x 3)
    jacobian_kernel(F, a, x, k, G, dG, work)      and dG[i, m, k, L] = dG_im/dF_kL

with F = I + grad u, a the auxiliary fields at the point, x the point, k the constants and
work a scratch array of WORK_SIZE numbers.  ``cell_quantities`` gives Pi_K, the cell means
of J and F, for output.
"""

from plexem.fem.loops import complete_template

WORK_SIZE = 320
# Columns of cell_quantities' output: Pi (row-major 3 x 3), mean J, mean F (row-major).
OUT_PI, OUT_J, OUT_F, NOUT = 0, 9, 10, 19

_TEMPLATE = r'''
import math

import numba
import numpy as np
from plexem.petsc import mat_set_values_local, ADD_VALUES
from plexem.views import row, row2, unowned
from plexem.fem.geometry import inv3
from plexem.fem.loops import (COL_CONSTRAINED, INSERT_CSR, INSERT_LOCAL, INSERT_MAP, MISSING,
                              NO_MAP, ROW_GHOST, _aux_t, _corners, _expand, _gather,
                              _jacobian_scratch, _point_t, _search, _solution_t, element_layout)

WORK_SIZE = 320
# True: the paper's three-field method (Pi in P0, the cell mean of G - p J I); False: the
# two-field variant (Pi = G - p J I at each quadrature point).  Set by TEMPLATE_TWO_FIELD.
PROJECTED = True
# Index of the augmented-Lagrangian coefficient gamma in the constants (-1: none), set by
# with_augmented_lagrangian.  Two-field only (see the module doc).
K_AUGMENTED = -1


@numba.njit(cache=True, inline="always")
def _fields_at(c, q, ue, fam, off, stride, tb, aux_n, aux_c, aux_q, cv, u, gu, a, ga):
    """u, grad u and the auxiliary fields at point q of cell c; not the auxiliary fields'
    gradients, which the mechanics kernels do not take (with nodal fibres that is 240 of
    the point's multiply-adds)."""
    _solution_t(ue, fam, off, stride, tb, u, gu, True, True)
    _aux_t(c, q, tb, aux_n, aux_c, aux_q, cv, a, ga, True, False)


@numba.njit(cache=True, inline="always")
def _deformation(gu, F, Finv):
    """F = I + grad u (components 0..2 of gu), F^-1; returns J = det F."""
    for i in range(3):
        for j in range(3):
            F[i, j] = gu[i, j] + (1.0 if i == j else 0.0)
    return inv3(F, Finv)


@numba.njit(cache=True, inline="always")
def _beta(Finv, tb, beta_q):
    """beta_q[b, m] = (F^-T grad N_b)_m = sum_L Finv[L, m] dN_b/dX_L."""
    for b in range(8):
        for m in range(3):
            beta_q[b, m] = (Finv[0, m] * tb[1, b] + Finv[1, m] * tb[2, b]
                            + Finv[2, m] * tb[3, b])


@numba.njit(cache=True)
def residual_cells(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi, dphi,
                   invj, wdet, aux_n, aux_c, aux_q, consts, rloc):
    """rloc[cell dofs] += condensed three-field residuals of ``cells`` (module doc).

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
            J = _deformation(gu, F, Finv)
            residual_kernel(unowned(F), unowned(a), unowned(x), unowned(consts), unowned(G),
                            unowned(work))
            w = wdet[c, q]
            _beta(Finv, tb, beta_q)
            if PROJECTED:
                for b in range(8):
                    for m in range(3):
                        bbar[b, m] += w * beta_q[b, m]
                for i in range(3):
                    for m in range(3):
                        Pi[i, m] += w * G[i, m]
            else:
                # Two-field variant: (G - p J I) beta at this point.
                for a_ in range(8):
                    for i in range(3):
                        s = 0.0
                        for m in range(3):
                            s += (G[i, m] - (u[3] * J if i == m else 0.0)) * beta_q[a_, m]
                        re[off[i] + a_ * stride[i]] += w * s
                        if K_AUGMENTED >= 0:  # a compile-time constant: no cost without
                            sj[a_, i] += w * J * beta_q[a_, i]
            vol += w
            jint += w * J
            rp -= w * (J - 1.0)
            jmin = min(jmin, J)
        if PROJECTED:
            p = u[3]
            for i in range(3):
                for m in range(3):
                    Pi[i, m] /= vol
                Pi[i, i] -= p * jint / vol
            for a_ in range(8):
                for i in range(3):
                    s = 0.0
                    for m in range(3):
                        s += Pi[i, m] * bbar[a_, m]
                    rloc[dofs[off[i] + a_ * stride[i]]] += s
        else:
            # Augmented Lagrangian: p -> p - gamma (int_K (J - 1)) / |K|.
            shift = gamma * (jint - vol) / vol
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
    """out[c] = (Pi_K row-major, mean J, mean F row-major) for ``cells``."""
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
            J = _deformation(gu, F, Finv)
            residual_kernel(unowned(F), unowned(a), unowned(x), unowned(consts), unowned(G),
                            unowned(work))
            w = wdet[c, q]
            vol += w
            out[c, 9] += w * J
            for i in range(3):
                for m in range(3):
                    out[c, 3 * i + m] += w * G[i, m]
                    out[c, 10 + 3 * i + m] += w * F[i, m]
        p = u[3]
        for j in range(out.shape[1]):
            out[c, j] /= vol
        for i in range(3):
            out[c, 4 * i] -= p * out[c, 9]


@numba.njit(cache=True, fastmath={"contract"})
def jacobian_cells_aij(cells, cell_dofs, cell_vertices, coords, uloc, fam, off, stride, phi,
                       dphi, invj, wdet, aux_n, aux_c, aux_q, consts, mode, mat, rowl, cold,
                       colo, ia_d, ja_d, a_d, ia_o, ja_o, a_o, ghost, pos):
    """Condensed three-field element Jacobians of ``cells`` added as ``mode`` says (see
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
    pfi = np.empty((3, 3))
    gradt = np.empty((3, 8))
    finvq = np.empty((nq, 3, 3))
    have_o = ia_o.shape[0] > 0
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
            J = _deformation(gu, F, Finv)
            jacobian_kernel(unowned(F), unowned(a), unowned(x), unowned(consts), unowned(G),
                            unowned(dG), unowned(work))
            w = wdet[c, q]
            wq[q] = w
            jq[q] = J
            for i in range(3):
                for m in range(3):
                    finvq[q, i, m] = Finv[i, m]
            _beta(Finv, tb, row(beta, q))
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
            Pi[i, i] -= p * jbar
        if not PROJECTED:
            # Augmented Lagrangian (module doc): the pressure seen by the stress is shifted
            # by -gamma times the cell's mean volume change, whose derivative adds
            # gamma/|K| (int J beta_a,i)(int J beta_b,k) below.
            p -= gamma * (jint - vol) / vol
            # Two-field variant: every term at its own point.  With wb = w beta, P = G - p J I
            # and beta_b = F^-T grad N_b, the three terms of K[i, k, a, b] (material, and the
            # two from P F^-T) are all of the form sum_L T[a, i, k, L] dN_b/dX_L:
            #   T = sum_m wb[a, m] dG[i, m, k, L] - wb[a, k] (P F^-T)[i, L]
            #       - p J wb[a, i] F^-1[L, k].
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
                for i in range(3):
                    for L in range(3):
                        pfi[i, L] = ((sq[q, i, 0] - (pj if i == 0 else 0.0)) * finvq[q, L, 0]
                                     + (sq[q, i, 1] - (pj if i == 1 else 0.0)) * finvq[q, L, 1]
                                     + (sq[q, i, 2] - (pj if i == 2 else 0.0)) * finvq[q, L, 2])
                for i in range(3):
                    for kc in range(i, 3):
                        for a_ in range(8):
                            wak = wbeta[a_, kc]
                            wai = pj * wbeta[a_, i]
                            for L in range(3):
                                tdg[a_, L] = (wbeta[a_, 0] * dgq[q, i, 0, kc, L]
                                              + wbeta[a_, 1] * dgq[q, i, 1, kc, L]
                                              + wbeta[a_, 2] * dgq[q, i, 2, kc, L]
                                              - wak * pfi[i, L] - wai * finvq[q, L, kc])
                        for a_ in range(8):
                            t0 = tdg[a_, 0]
                            t1 = tdg[a_, 1]
                            t2 = tdg[a_, 2]
                            for b in range(8):
                                kb[i, kc, a_, b] += t0 * gradt[0, b] + t1 * gradt[1, b] + \
                                    t2 * gradt[2, b]
                for i in range(3):
                    for a_ in range(8):
                        kb[i, 3, a_, 0] -= jq[q] * wbeta[a_, i]
            if gamma != 0.0:
                gv = gamma / vol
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
                            t = (dgq[q, i, m, kc, 0] * gradn[q, b, 0]
                                 + dgq[q, i, m, kc, 1] * gradn[q, b, 1]
                                 + dgq[q, i, m, kc, 2] * gradn[q, b, 2])
                            if i == m:
                                t -= p * jq[q] * beta[q, b, kc]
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
                kb[i, 3, a_, 0] = -jbar * bbar[a_, i]
                s = 0.0
                for q in range(nq):
                    s -= wq[q] * jq[q] * beta[q, a_, i]
                kb[3, i, 0, a_] = s
            active[i, 3] = True
            active[3, i] = True
        active[3, 3] = False
        # <insert element c>
    return out


# <jacobian_cells>
'''

TEMPLATE = complete_template(_TEMPLATE)
# The Q1/P0 two-field u-p method with full quadrature (Pi = G - p J I pointwise).
TEMPLATE_TWO_FIELD = TEMPLATE.replace("\nPROJECTED = True\n", "\nPROJECTED = False\n")
TEMPLATES = {"three_field": TEMPLATE, "two_field": TEMPLATE_TWO_FIELD}


def with_augmented_lagrangian(template, index):
    """``template`` reading the augmented-Lagrangian coefficient gamma from consts[index]."""
    return template.replace("\nK_AUGMENTED = -1\n", f"\nK_AUGMENTED = {index}\n")
